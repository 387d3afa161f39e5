//! The hand-written backward passes against central finite differences of the loss.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_inputs::Modality;
use blindswitch_model::ae::{AeArch, Autoencoder};
use blindswitch_model::lstm::{AttnLstm, Batch, LossConfig, LstmArch, Workspace};

fn wave(i: usize, f: f32) -> f32 {
    0.5 + 0.4 * (i as f32 * f).sin()
}

fn small_batch(inputs: usize) -> Batch {
    let (batch, steps) = (3, 7);
    let n = batch * steps * inputs;
    Batch {
        batch,
        steps,
        inputs: (0..n).map(|i| wave(i, 0.37)).collect(),
        targets: (0..n).map(|i| wave(i, 0.91)).collect(),
        // The last two steps of sequence 2 are padding.
        loss_mask: (0..batch * steps)
            .map(|r| if r % batch == 2 && r / batch >= 5 { 0.0 } else { 1.0 })
            .collect(),
        segments: vec![vec![(0, 3), (4, 6)], vec![(1, 6)], vec![(0, 2), (3, 4)]],
    }
}

fn check_lstm(attention: bool, gamma: f32, floor: f32, gain: f32) {
    let arch = LstmArch {
        modalities: vec![
            (Modality::TactileWhole, 2),
            (Modality::TactileThumb, 2),
            (Modality::Joints, 3),
            (Modality::Torques, 2),
        ],
        hidden: 5,
        attention,
        attention_hidden: 4,
        attention_floor: floor,
        attention_gain: gain,
    };
    let batch = small_batch(arch.inputs());
    let weights: Vec<f32> = (0..arch.inputs()).map(|i| 1.0 + i as f32 * 0.25).collect();
    let cfg = LossConfig::for_shards(weights, gamma, std::slice::from_ref(&batch));
    let mut model = AttnLstm::new(arch.clone(), arch.init(7));
    let mut ws = Workspace::default();
    let loss_at = |m: &AttnLstm, ws: &mut Workspace| {
        m.forward(&batch, ws);
        m.loss(&batch, &cfg, ws, None).total()
    };
    model.forward(&batch, &mut ws);
    let mut grad = vec![0.0f32; model.params.len()];
    let parts = model.loss(&batch, &cfg, &mut ws, Some(&mut grad));
    assert!(parts.mse > 0.0);
    if gamma > 0.0 {
        assert!(parts.constraint > 0.0, "the constraint contributes");
    }
    let eps = 1e-3f32;
    let mut worst = 0.0f64;
    for spec in model.params.specs().to_vec() {
        for i in spec.range.clone() {
            let orig = model.params.data[i];
            model.params.data[i] = orig + eps;
            let up = loss_at(&model, &mut ws);
            model.params.data[i] = orig - eps;
            let down = loss_at(&model, &mut ws);
            model.params.data[i] = orig;
            let numeric = (up - down) / (2.0 * f64::from(eps));
            let analytic = f64::from(grad[i]);
            let err = (numeric - analytic).abs();
            assert!(
                err <= 2e-4 + 2e-2 * numeric.abs(),
                "{} [{}]: analytic {analytic:.6e}, numeric {numeric:.6e}",
                spec.name,
                i - spec.range.start
            );
            worst = worst.max(err);
        }
    }
    eprintln!("attention {attention}, gamma {gamma}: worst abs error {worst:.2e}");
}

#[test]
fn attention_lstm_with_constraint_matches_finite_differences() {
    check_lstm(true, 0.5, 0.0, 1.0);
    check_lstm(true, 0.5, 0.3, 1.0);
    check_lstm(true, 0.5, 0.3, 4.0);
}

#[test]
fn plain_lstm_matches_finite_differences() {
    check_lstm(false, 0.0, 0.0, 1.0);
}

#[test]
fn constraint_without_attention_matches_finite_differences() {
    check_lstm(false, 2.0, 0.0, 1.0);
}

#[test]
fn autoencoder_matches_finite_differences() {
    let arch = AeArch { input: 9, hidden: vec![6], features: 3 };
    let mut ae = Autoencoder::init(arch, "ae.t", 3);
    let rows = 5;
    let x: Vec<f32> = (0..rows * 9).map(|i| wave(i, 0.53)).collect();
    let mut grad = vec![0.0f32; ae.params.len()];
    ae.loss(&x, rows, Some(&mut grad)).unwrap();
    let eps = 1e-3f32;
    for (i, analytic) in grad.iter().enumerate() {
        let orig = ae.params.data[i];
        ae.params.data[i] = orig + eps;
        let up = ae.loss(&x, rows, None).unwrap();
        ae.params.data[i] = orig - eps;
        let down = ae.loss(&x, rows, None).unwrap();
        ae.params.data[i] = orig;
        let numeric = (up - down) / (2.0 * f64::from(eps));
        let analytic = f64::from(*analytic);
        assert!(
            (numeric - analytic).abs() <= 2e-5 + 2e-2 * numeric.abs(),
            "param {i}: {analytic:e} vs {numeric:e}"
        );
    }
}

#[test]
fn online_step_matches_the_batched_forward_pass() {
    let arch = LstmArch {
        modalities: vec![
            (Modality::TactileWhole, 10),
            (Modality::TactileThumb, 10),
            (Modality::Joints, 16),
            (Modality::Torques, 16),
        ],
        hidden: 100,
        attention: true,
        attention_hidden: 64,
        attention_floor: 0.0,
        // Not the paper's 1, so the online path's gain is checked against the batched one.
        attention_gain: 4.0,
    };
    let model = AttnLstm::new(arch.clone(), arch.init(1));
    let mut batch = small_batch(arch.inputs());
    batch.batch = 1;
    batch.steps = 20;
    batch.inputs.truncate(20 * arch.inputs());
    let mut ws = Workspace::default();
    model.forward(&batch, &mut ws);
    let mut state = model.online();
    for t in 0..20 {
        model.step(&mut state, &batch.inputs[t * 52..(t + 1) * 52]);
        let y = &model.predictions(&ws)[t * 52..(t + 1) * 52];
        let h = &model.hidden(&ws)[t * 100..(t + 1) * 100];
        for (a, b) in state.y.iter().zip(y).chain(state.h.iter().zip(h)) {
            assert!((a - b).abs() < 1e-5, "step {t}: {a} vs {b}");
        }
        let all = model.attention(&ws);
        let al = &all[t * 4..(t + 1) * 4];
        assert!((state.alpha.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        for (a, b) in state.alpha.iter().zip(al) {
            assert!((a - b).abs() < 1e-5);
        }
    }
}

#[test]
fn an_online_run_steps_with_the_weights_it_began_with() {
    let arch = LstmArch {
        modalities: vec![(Modality::TactileWhole, 10), (Modality::Joints, 16), (Modality::Torques, 16)],
        hidden: 20,
        attention: true,
        attention_hidden: 8,
        attention_floor: 0.0,
        attention_gain: 1.0,
    };
    let mut model = AttnLstm::new(arch.clone(), arch.init(3));
    let pristine = model.clone();
    let mut begun = model.online();
    for v in &mut model.params.data {
        *v *= 1.5;
    }
    let mut after = model.online();
    let mut reference = pristine.online();
    let x: Vec<f32> = (0..arch.inputs()).map(|i| 0.2 + 0.01 * i as f32).collect();
    for t in 0..3 {
        model.step(&mut begun, &x);
        model.step(&mut after, &x);
        pristine.step(&mut reference, &x);
        assert_eq!((&begun.y, &begun.h), (&reference.y, &reference.h), "step {t}: the weights at the start");
        assert_ne!(after.y, reference.y, "step {t}: a run begun after the change steps with the new weights");
    }
}
