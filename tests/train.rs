//! `blindswitch train` on real (small) data: the autoencoders and a policy variant train from
//! their configs, a policy run stopped mid-way resumes from its checkpoint and ends with the
//! same bits as a run that was never stopped, and the model file runs as it is.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::ops::ControlFlow;
use std::path::Path;

use blindswitch_integration::TestRig;
use blindswitch_training::config::TrainConfig;
use blindswitch_training::{train_policy, TrainError};

fn policy_config(dir: &Path, epochs: usize) -> blindswitch_training::PolicyConfig {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let TrainConfig::Policy(mut cfg) = TrainConfig::load(&repo.join("deploy/train/variant-i.toml")).unwrap()
    else {
        panic!("variant-i.toml is a policy config");
    };
    cfg.dataset = dir.join("dataset");
    cfg.autoencoders = dir.join("ae.safetensors");
    cfg.optim.epochs = epochs;
    cfg.optim.checkpoint_every = 4;
    cfg.optim.val_every = 3;
    cfg
}

#[test]
fn training_resumes_from_its_checkpoint_bit_for_bit() {
    let rig = TestRig::new("it-train", 200);
    let dir = rig.dir.path();
    let d = |p: &str| dir.join(p).display().to_string();
    rig.run(&["collect", "--out", &d("demos"), "--objects", "trained-a", "--positions", "2", "--reps", "1"]);
    rig.run(&["dataset", "build", "--demos", &d("demos"), "--out", &d("dataset"), "--val-fraction", "0.5"]);
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let ae_cfg = repo.join("deploy/train/autoencoders.toml");
    let out = rig.run(&[
        "train",
        ae_cfg.to_str().unwrap(),
        "--dataset",
        &d("dataset"),
        "--epochs",
        "3",
        "--out",
        &d("ae.safetensors"),
    ]);
    assert!(out.contains("whole 1104 -> 10"), "{out}");

    let mut straight = policy_config(dir, 12);
    straight.out = dir.join("straight.safetensors");
    let a = train_policy(&straight, true, |_| ControlFlow::Continue(())).unwrap();

    let mut stopped = policy_config(dir, 12);
    stopped.out = dir.join("stopped.safetensors");
    let e = train_policy(&stopped, true, |p| {
        if p.epoch == 7 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })
    .unwrap_err();
    assert!(matches!(e, TrainError::Interrupted { epoch: 7, .. }), "{e}");
    let b = train_policy(&stopped, false, |_| ControlFlow::Continue(())).unwrap();
    assert_eq!(b.resumed_from, 7);
    assert_eq!(b.epochs_run, 5);
    assert_eq!(a.model.lstm.params.data, b.model.lstm.params.data, "resumed = uninterrupted, bit for bit");
    assert_eq!(a.model.meta.training.best_epoch, b.model.meta.training.best_epoch);

    // The file the CLI's services load is the one written.
    let loaded = blindswitch_model::Model::load(&stopped.out).unwrap();
    assert_eq!(loaded.lstm.params.data, b.model.lstm.params.data);
    assert_eq!(loaded.meta.variant, "I");
    assert_eq!(loaded.meta.dataset_hash.len(), 64);
}
