//! Training on a small synthetic switching task: the loss goes down, and the loop constraint
//! pulls the hidden state back to where each sub-task started, measurably more than the same
//! model trained without it.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_inputs::Modality;
use blindswitch_model::{Adam, AttnLstm, Batch, LossConfig, LstmArch};
use blindswitch_training::data::Sequences;
use blindswitch_training::{batch_gradient, batch_loss};

/// Sequences of two sub-tasks: "reach" (joints ramp out, no touch) then "return" (touch on,
/// joints ramp back). Each sequence has its own speed, so the switch comes at another tick.
fn task(shards: usize) -> Vec<Batch> {
    let (n, t_n, i_n) = (8usize, 48usize, 6usize);
    let mut x = vec![0.0f32; n * t_n * i_n];
    let mut segments = Vec::new();
    for s in 0..n {
        let switch = 16 + 2 * s;
        for t in 0..t_n {
            let phase = if t < switch {
                t as f32 / switch as f32
            } else {
                1.0 - (t - switch) as f32 / (t_n - switch) as f32
            };
            let touch = if t >= switch { 0.8 } else { 0.2 };
            let row = &mut x[(s * t_n + t) * i_n..(s * t_n + t + 1) * i_n];
            row[0] = touch;
            row[1] = 0.3 + 0.5 * touch * phase;
            for j in 0..4 {
                row[2 + j] = 0.1 + 0.8 * phase * (0.5 + 0.15 * j as f32);
            }
        }
        segments.push(vec![(0, switch - 1), (switch, t_n - 1)]);
    }
    let seqs = Sequences {
        n,
        t: t_n,
        inputs: i_n,
        x,
        lengths: vec![t_n; n],
        segments,
        layout: vec![(Modality::TactileWhole, 2), (Modality::Joints, 4)],
    };
    seqs.shards(shards, 2, None)
}

struct Run {
    first_mse: f64,
    last_mse: f64,
    loop_gap: f64,
}

fn train(gamma: f32) -> Run {
    let arch = LstmArch {
        modalities: vec![(Modality::TactileWhole, 2), (Modality::Joints, 4)],
        hidden: 16,
        attention: true,
        attention_hidden: 8,
        attention_floor: 0.0,
        attention_gain: 1.0,
    };
    let data = task(2);
    let cfg = LossConfig::for_shards(vec![1.0; 6], gamma, &data);
    let probe = LossConfig::for_shards(vec![1.0; 6], 0.0, &data);
    let mut model = AttnLstm::new(arch.clone(), arch.init(11));
    let mut adam = Adam::new(model.params.len(), 1e-2, 1.0);
    let (mut ws, mut grads) = (Vec::new(), Vec::new());
    let first_mse = batch_loss(&model, &data, &probe, &mut ws).mse;
    for _ in 0..400 {
        batch_gradient(&model, &data, &cfg, &mut ws, &mut grads);
        adam.update(&mut model.params.data, &grads[0]);
    }
    let end = batch_loss(&model, &data, &probe, &mut ws);
    Run { first_mse, last_mse: end.mse, loop_gap: end.loop_gap / end.segments as f64 }
}

#[test]
fn training_converges_and_the_constraint_closes_the_loops() {
    let plain = train(0.0);
    let constrained = train(0.05);
    eprintln!(
        "plain: mse {:.5} -> {:.5}, gap {:.4}; constrained: mse {:.5} -> {:.5}, gap {:.4}",
        plain.first_mse,
        plain.last_mse,
        plain.loop_gap,
        constrained.first_mse,
        constrained.last_mse,
        constrained.loop_gap
    );
    assert!(plain.last_mse < 0.1 * plain.first_mse, "the plain model learns the task");
    assert!(constrained.last_mse < 0.1 * constrained.first_mse, "the constrained model learns it too");
    assert!(
        constrained.loop_gap < 0.5 * plain.loop_gap,
        "the constraint shrinks ||h(end) - h(start)||: {} vs {}",
        constrained.loop_gap,
        plain.loop_gap
    );
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let a = train(0.05);
    let b = train(0.05);
    assert_eq!(a.last_mse.to_bits(), b.last_mse.to_bits());
    assert_eq!(a.loop_gap.to_bits(), b.loop_gap.to_bits());
}
