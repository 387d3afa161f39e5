//! `bench train` and `bench infer`: the hand-written AE-LSTM kernels against the reference
//! figures (PyTorch 2.15 eager, 2 threads: 0.63 s per epoch at 40 x 600, 87 us per online
//! step).
#![allow(clippy::disallowed_methods, reason = "benchmarks measure wall time")]

use std::time::Instant;

use blindswitch_inputs::Modality;
use blindswitch_model::{Adam, AttnLstm, Batch, LossConfig, LstmArch};
use blindswitch_training::batch_gradient;

/// One tactile frame through the encoder service's computation (baseline subtracted, scaled,
/// both autoencoders' encoders) with the shipped model: median and p99 in microseconds, or
/// None where the model file is not here.
fn encoder_step(steps: usize) -> anyhow::Result<Option<(f64, f64)>> {
    let path = std::path::Path::new(blindswitch_model::VARIANT_I);
    if !path.exists() {
        return Ok(None);
    }
    let (model, _) = blindswitch_encoder::load_model(path)?;
    let mut encoder = blindswitch_encoder::Encoder::new(model);
    encoder.start(0);
    let mut frame = blindswitch_schemas::TactileFrame { fresh: [true; 18], ..Default::default() };
    frame.raw.iter_mut().enumerate().for_each(|(i, v)| *v = 32_000 + (i % 97) as u16);
    let mut per_step = Vec::new();
    for batch in 0..(steps / 100).max(10) {
        let t0 = Instant::now();
        for k in 0..100 {
            frame.stamp_ns = (batch * 100 + k) as u64;
            std::hint::black_box(encoder.encode(&frame));
        }
        per_step.push(t0.elapsed().as_secs_f64() / 100.0 * 1e6);
    }
    per_step.sort_by(f64::total_cmp);
    let p = |q: f64| per_step[((per_step.len() - 1) as f64 * q) as usize];
    Ok(Some((p(0.5), p(0.99))))
}

/// The default variant I shape (docs/reference.md, the default model).
fn default_arch(attention: bool) -> LstmArch {
    let mut modalities = vec![(Modality::TactileWhole, 10)];
    if attention {
        modalities.push((Modality::TactileThumb, 10));
    }
    modalities.extend([(Modality::Joints, 16), (Modality::Torques, 16)]);
    LstmArch {
        modalities,
        hidden: 100,
        attention,
        attention_hidden: 64,
        attention_floor: 0.0,
        attention_gain: 1.0,
    }
}

fn synthetic_shards(arch: &LstmArch, batch: usize, steps: usize, shards: usize) -> Vec<Batch> {
    let i_n = arch.inputs();
    (0..shards)
        .map(|s| {
            let b = (s..batch).step_by(shards).count();
            let wave = |k: usize, f: f32| 0.5 + 0.3 * ((k as f32) * f + s as f32).sin();
            Batch {
                batch: b,
                steps,
                inputs: (0..steps * b * i_n).map(|k| wave(k, 0.011)).collect(),
                targets: (0..steps * b * i_n).map(|k| wave(k, 0.013)).collect(),
                loss_mask: vec![1.0; steps * b],
                segments: (0..b).map(|_| (0..steps / 60).map(|k| (k * 60, k * 60 + 59)).collect()).collect(),
            }
        })
        .collect()
}

pub fn train_bench(
    batch: usize,
    steps: usize,
    epochs: usize,
    shards: usize,
    json: bool,
) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for (name, attention, gamma) in [("I", true, 1e-3f32), ("IV", false, 0.0)] {
        let arch = default_arch(attention);
        let mut model = AttnLstm::new(arch.clone(), arch.init(0));
        let data = synthetic_shards(&arch, batch, steps, shards);
        let cfg = LossConfig::for_shards(vec![1.0; arch.inputs()], gamma, &data);
        let mut adam = Adam::new(model.params.len(), 1e-3, 0.0);
        let (mut ws, mut grads) = (Vec::new(), Vec::new());
        let mut times = Vec::new();
        for e in 0..epochs + 1 {
            let t0 = Instant::now();
            batch_gradient(&model, &data, &cfg, &mut ws, &mut grads);
            adam.update(&mut model.params.data, &grads[0]);
            // The first epoch allocates the workspaces: not measured.
            if e > 0 {
                times.push(t0.elapsed().as_secs_f64());
            }
        }
        times.sort_by(f64::total_cmp);
        rows.push((name, arch.inputs(), times[times.len() / 2], times[0], model.params.digest()));
    }
    if json {
        let v: Vec<_> = rows
            .iter()
            .map(|(n, i, med, min, digest)| {
                serde_json::json!({"variant": n, "inputs": i, "median_s": med, "min_s": min, "params_digest": digest})
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("one training epoch (forward + backward + Adam), batch {batch} x {steps} steps, {shards} shards, {epochs} epochs");
        println!(
            "variant  inputs  median s/epoch  best s/epoch  params after      (PyTorch 2.15 eager: 0.63 s; target <= 0.09 s)"
        );
        for (n, i, med, min, digest) in rows {
            println!("{n:<8} {i:>6}  {med:>14.4}  {min:>12.4}  {digest}");
        }
        println!("(params after: a digest of the weights after the last epoch; equal digests, equal bits)");
    }
    Ok(())
}

pub fn infer_bench(steps: usize, json: bool) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for (name, attention) in [("I", true), ("IV", false)] {
        let arch = default_arch(attention);
        let model = AttnLstm::new(arch.clone(), arch.init(0));
        let x: Vec<f32> = (0..arch.inputs()).map(|i| 0.5 + 0.01 * i as f32).collect();
        let mut state = model.online();
        for _ in 0..1000 {
            model.step(&mut state, &x);
        }
        // Batches of 100 steps, so the clock's own cost stays out of the figure.
        let mut per_step = Vec::new();
        for _ in 0..steps / 100 {
            let t0 = Instant::now();
            for _ in 0..100 {
                model.step(&mut state, &x);
            }
            per_step.push(t0.elapsed().as_secs_f64() / 100.0 * 1e6);
        }
        per_step.sort_by(f64::total_cmp);
        let p = |q: f64| per_step[((per_step.len() - 1) as f64 * q) as usize];
        rows.push((name, arch.inputs(), p(0.5), p(0.99)));
    }
    let encoder = encoder_step(steps)?;
    if json {
        let mut v: Vec<_> = rows
            .iter()
            .map(|(n, i, med, p99)| serde_json::json!({"variant": n, "inputs": i, "median_us": med, "p99_us": p99}))
            .collect();
        if let Some((med, p99)) = encoder {
            v.push(
                serde_json::json!({"encoder": blindswitch_model::VARIANT_I, "median_us": med, "p99_us": p99}),
            );
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("one online step, batch 1 (attention + LSTM + head), {steps} steps");
        println!("variant  inputs  median us  p99 us   (PyTorch 2.15 eager: 87 us; target <= 5 us)");
        for (n, i, med, p99) in rows {
            println!("{n:<8} {i:>6}  {med:>9.2}  {p99:>6.2}");
        }
        match encoder {
            Some((med, p99)) => println!(
                "encoder  1104+186 {med:>7.2}  {p99:>6.2}   (one tactile frame through both encoders, shipped model)"
            ),
            None => println!("encoder: {} not here (run from the repository)", blindswitch_model::VARIANT_I),
        }
    }
    Ok(())
}
