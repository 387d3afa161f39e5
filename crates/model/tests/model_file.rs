//! The model file: saved and loaded it gives the same outputs bit for bit; a file whose
//! tensors or description do not fit is refused with the tensor or field named.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::collections::HashMap;

use blindswitch_inputs::ModalityBounds;
use blindswitch_inputs::{Bounds, Modality};
use blindswitch_model::file::{Model, ModelMeta, FORMAT, THUMB, WHOLE};
use blindswitch_model::{AeArch, AttnLstm, Autoencoder, LstmArch, ModelFileError, TrainingRecord};

fn model() -> Model {
    let whole = AeArch { input: 1104, hidden: vec![16], features: 10 };
    let thumb = AeArch { input: 186, hidden: vec![16], features: 10 };
    let lstm = LstmArch {
        modalities: vec![
            (Modality::TactileWhole, 10),
            (Modality::TactileThumb, 10),
            (Modality::Joints, 16),
            (Modality::Torques, 16),
        ],
        hidden: 12,
        attention: true,
        attention_hidden: 8,
        attention_floor: 0.0,
        attention_gain: 1.0,
    };
    let b = |n| Bounds { min: vec![-1.0; n], max: vec![1.0; n] };
    Model {
        meta: ModelMeta {
            format: FORMAT,
            name: "test".into(),
            variant: "I".into(),
            constraint_gamma: 0.001,
            predict_ahead: 2,
            tick_ns: blindswitch_schemas::timing::TICK_NS,
            lstm: lstm.clone(),
            ae_whole: whole.clone(),
            ae_thumb: thumb.clone(),
            bounds: ModalityBounds { joints: b(16), torques: b(16), tactile: b(54) },
            dataset_hash: "abc".into(),
            software: "test".into(),
            training: TrainingRecord::default(),
            provenance: Default::default(),
        },
        whole: Autoencoder::init(whole, WHOLE, 1).encoder_only(WHOLE),
        thumb: Autoencoder::init(thumb, THUMB, 2).encoder_only(THUMB),
        lstm: AttnLstm::new(lstm.clone(), lstm.init(3)),
    }
}

fn outputs(m: &Model) -> Vec<u32> {
    let whole: Vec<f32> = (0..1104).map(|i| 0.5 + 0.3 * (i as f32 * 0.1).sin()).collect();
    let thumb = whole[..186].to_vec();
    let (mut fw, mut ft) = (Vec::new(), Vec::new());
    m.whole.online().encode(&whole, &mut fw);
    m.thumb.online().encode(&thumb, &mut ft);
    let mut state = m.lstm.online();
    let mut out: Vec<u32> = fw.iter().chain(&ft).map(|v| v.to_bits()).collect();
    for t in 0..5 {
        let x: Vec<f32> =
            fw.iter().chain(&ft).copied().chain((0..32).map(|i| 0.1 * (i + t) as f32 % 0.9)).collect();
        m.lstm.step(&mut state, &x);
        out.extend(state.y.iter().chain(&state.h).chain(&state.alpha).map(|v| v.to_bits()));
    }
    out
}

#[test]
fn a_model_file_round_trips_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    let m = model();
    m.save(&path).unwrap();
    let back = Model::load(&path).unwrap();
    assert_eq!(back.meta, m.meta);
    assert_eq!(back.lstm.params.data, m.lstm.params.data);
    assert_eq!(outputs(&back), outputs(&m));
    // A model file carries only the encoders: asking it to reconstruct is an error, not a panic.
    assert_eq!(back.whole.loss(&vec![0.5; 1104], 1, None), Err(blindswitch_model::ae::NoDecoder));
}

/// Rewrites a saved file with its metadata JSON and tensors changed by `edit`.
fn rewrite(
    path: &std::path::Path,
    edit: impl FnOnce(&mut serde_json::Value, &mut Vec<(String, Vec<usize>, Vec<u8>)>),
) {
    let bytes = std::fs::read(path).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut meta: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["blindswitch"]).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
        st.tensors().into_iter().map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut meta, &mut tensors);
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(n, s, d)| {
            (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), d).unwrap())
        })
        .collect();
    let md = HashMap::from([("blindswitch".to_owned(), meta.to_string())]);
    std::fs::write(path, safetensors::serialize(views, Some(md)).unwrap()).unwrap();
}

#[test]
fn wrong_shapes_and_missing_fields_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");

    model().save(&path).unwrap();
    rewrite(&path, |meta, _| meta["lstm"]["hidden"] = 13.into());
    let e = Model::load(&path).unwrap_err();
    assert!(
        matches!(&e, ModelFileError::Shape { name, expected, found, .. }
            if name == "attn.w1.w" && expected == &vec![13 + 52, 8] && found == &vec![12 + 52, 8]),
        "{e}"
    );
    assert!(e.to_string().contains("m.safetensors"), "the error names the file: {e}");

    model().save(&path).unwrap();
    rewrite(&path, |meta, _| {
        meta.as_object_mut().unwrap().remove("bounds");
    });
    let e = Model::load(&path).unwrap_err();
    assert!(e.to_string().contains("bounds"), "{e}");

    model().save(&path).unwrap();
    rewrite(&path, |_, tensors| tensors.retain(|(n, _, _)| n != "head.b"));
    let e = Model::load(&path).unwrap_err();
    assert!(matches!(&e, ModelFileError::MissingTensor { name, .. } if name == "head.b"), "{e}");

    model().save(&path).unwrap();
    rewrite(&path, |meta, _| meta["lstm"]["modalities"][0][1] = 9.into());
    let e = Model::load(&path).unwrap_err();
    assert!(matches!(&e, ModelFileError::Metadata { field, .. } if field == "lstm.modalities"), "{e}");

    std::fs::write(&path, b"not a model").unwrap();
    assert!(matches!(Model::load(&path).unwrap_err(), ModelFileError::Format { .. }));
}

#[test]
fn metadata_that_claims_too_much_or_too_little_is_refused_before_anything_is_allocated() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    let refused = |edit: &dyn Fn(&mut serde_json::Value), field: &str| {
        model().save(&path).unwrap();
        rewrite(&path, |meta, _| edit(meta));
        let e = Model::load(&path).unwrap_err();
        assert!(matches!(&e, ModelFileError::Metadata { field: f, .. } if f == field), "{field}: {e}");
    };
    // A hidden size whose weights would not fit in memory (the loader used to abort on it).
    refused(&|m| m["lstm"]["hidden"] = serde_json::json!(1u64 << 40), "lstm.hidden");
    refused(&|m| m["ae_thumb"]["hidden"] = serde_json::json!([1u64 << 40]), "ae_thumb");
    refused(&|m| m["ae_whole"]["input"] = 1103.into(), "ae_whole.input");
    // Bounds that the encoder would index past (it used to panic on its receive thread).
    refused(&|m| m["bounds"]["tactile"]["min"] = serde_json::json!([]), "bounds");
    refused(&|m| m["bounds"]["joints"]["max"] = serde_json::Value::from(vec![1.0; 15]), "bounds");
    // A name becomes a file name of recordings: no path in it.
    refused(&|m| m["name"] = "../../etc/x".into(), "name");
    refused(&|m| m["name"] = "a/b".into(), "name");
    refused(&|m| m["name"] = "".into(), "name");
    // A larger tensor in the file than the metadata describes is a shape error, found before
    // the parameters are allocated.
    model().save(&path).unwrap();
    rewrite(&path, |meta, _| meta["lstm"]["attention_hidden"] = 9.into());
    assert!(matches!(Model::load(&path).unwrap_err(), ModelFileError::Shape { .. }));
}
