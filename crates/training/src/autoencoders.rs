//! The two tactile autoencoders, trained on every real tick of the training split (padding
//! excluded), the epoch with the lowest validation reconstruction error kept. Both train at
//! once, one thread each.

use blindswitch_dataset::{Dataset, SplitTensors};
use blindswitch_model::ae::NoDecoder;
use blindswitch_model::file::{AeFile, AeMeta, FORMAT, THUMB, WHOLE};
use blindswitch_model::{Adam, AeArch, Autoencoder, TrainingRecord};
use blindswitch_schemas::layout::{TACTILE_VALUES, THUMB_TACTILE_VALUES};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::AeConfig;
use crate::{software, Progress, TrainError};

fn real_rows(split: &SplitTensors, values: &[f32], width: usize) -> Vec<f32> {
    let mut out = Vec::new();
    for (r, m) in split.mask.iter().enumerate() {
        if *m > 0.0 {
            out.extend_from_slice(&values[r * width..(r + 1) * width]);
        }
    }
    out
}

struct Fit {
    ae: Autoencoder,
    best_epoch: usize,
    best_val: f64,
    train: f64,
}

fn fit(
    mut ae: Autoencoder,
    train: &[f32],
    val: &[f32],
    cfg: &AeConfig,
    seed: u64,
    mut progress: impl FnMut(usize, f64, f64),
) -> Result<Fit, NoDecoder> {
    let width = ae.arch.input;
    let rows = train.len() / width;
    let val_rows = val.len() / width;
    let mut adam = Adam::new(ae.params.len(), cfg.lr, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut order: Vec<usize> = (0..rows).collect();
    let mut grad = vec![0.0f32; ae.params.len()];
    let mut best = (f64::INFINITY, 0usize, ae.params.data.clone(), 0.0);
    let mut mb = Vec::with_capacity(cfg.batch * width);
    for epoch in 1..=cfg.epochs {
        order.shuffle(&mut rng);
        let mut train_loss = 0.0;
        for chunk in order.chunks(cfg.batch.max(1)) {
            mb.clear();
            for &r in chunk {
                mb.extend_from_slice(&train[r * width..(r + 1) * width]);
            }
            grad.iter_mut().for_each(|g| *g = 0.0);
            train_loss += ae.loss(&mb, chunk.len(), Some(&mut grad))? * chunk.len() as f64 / rows as f64;
            adam.update(&mut ae.params.data, &grad);
        }
        let val_loss = if val_rows > 0 { ae.loss(val, val_rows, None)? } else { train_loss };
        if val_loss < best.0 {
            best = (val_loss, epoch, ae.params.data.clone(), train_loss);
        }
        progress(epoch, train_loss, val_loss);
    }
    ae.params.data = best.2;
    Ok(Fit { ae, best_epoch: best.1, best_val: best.0, train: best.3 })
}

/// Trains both autoencoders and writes them (with decoders) to `cfg.out`.
pub fn train_autoencoders(
    cfg: &AeConfig,
    mut progress: impl FnMut(Progress) + Send,
) -> Result<AeFile, TrainError> {
    let data = Dataset::open(&cfg.dataset)?;
    let arch = |input| AeArch { input, hidden: cfg.hidden.clone(), features: cfg.features };
    let whole_train = real_rows(&data.train, &data.train.tactile_whole, TACTILE_VALUES);
    let whole_val = real_rows(&data.val, &data.val.tactile_whole, TACTILE_VALUES);
    let thumb_train = real_rows(&data.train, &data.train.tactile_thumb, THUMB_TACTILE_VALUES);
    let thumb_val = real_rows(&data.val, &data.val.tactile_thumb, THUMB_TACTILE_VALUES);
    let whole0 = Autoencoder::init(arch(TACTILE_VALUES), WHOLE, cfg.seed);
    let thumb0 = Autoencoder::init(arch(THUMB_TACTILE_VALUES), THUMB, cfg.seed + 1);
    // The whole-hand one is ~6x the work: it reports progress, the thumb one runs beside it.
    let (whole, thumb) = std::thread::scope(|s| {
        let thumb = s.spawn(|| fit(thumb0, &thumb_train, &thumb_val, cfg, cfg.seed + 1, |_, _, _| {}));
        let mut best = f64::INFINITY;
        let whole = fit(whole0, &whole_train, &whole_val, cfg, cfg.seed, |epoch, train_loss, val_loss| {
            best = best.min(val_loss);
            progress(Progress { epoch, epochs: cfg.epochs, train_loss, val_loss, best_val_loss: best });
        });
        (whole, thumb.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
    });
    let (whole, thumb) = (
        whole.map_err(|e| TrainError::Mismatch(e.to_string()))?,
        thumb.map_err(|e| TrainError::Mismatch(e.to_string()))?,
    );
    let file = AeFile {
        meta: AeMeta {
            format: FORMAT,
            ae_whole: whole.ae.arch.clone(),
            ae_thumb: thumb.ae.arch.clone(),
            bounds: data.manifest.bounds.clone(),
            dataset_hash: data.manifest.content_hash.clone(),
            software: software(),
            val_mse: [whole.best_val, thumb.best_val],
            training: TrainingRecord {
                seed: cfg.seed,
                epochs: cfg.epochs,
                best_epoch: whole.best_epoch,
                best_val_loss: whole.best_val,
                train_loss: whole.train,
                config: serde_json::to_value(cfg).unwrap_or_default(),
            },
        },
        whole: whole.ae,
        thumb: thumb.ae,
    };
    file.save(&cfg.out)?;
    Ok(file)
}
