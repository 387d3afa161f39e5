//! `fuzz`: every decoder of outside input, fed random and mutated inputs on stable Rust.
//!
//! Each target starts from valid inputs (a message of each type encoded, a shipped protocol,
//! profile and model, a recording, CAN frames, XELA messages) and feeds its decoder a mix of
//! random bytes and those inputs mutated (bits flipped, bytes set to edge values, 4-byte
//! length fields overwritten with huge ones, cut short, spliced), from a seeded ChaCha stream,
//! so a run is repeatable. A decoder must return, Ok or Err: a panic is caught, counted and
//! its input saved under `--crashes`; the slowest input is reported (a hang shows there), and
//! so is the process's peak resident memory (an allocation sized from a length field shows
//! there).
#![allow(clippy::disallowed_methods, reason = "a benchmark measures wall time")]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use blindswitch_schemas::control::{
    JudgeRequest, ResetRequest, RunRequest, TrialAck, TrialRecord, TrialStart,
};
use blindswitch_schemas::{
    encode, AnyMessage, DeviceStatus, HandCommand, HandState, Message, Ping, PolicyOutput, TactileFeatures,
    TactileFrame, TeacherState, TrialEvent, WorldState,
};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Decoders of outside input, each fed random and mutated inputs.
///
/// Examples:
///   blindswitch-dev fuzz                      # 1,000,000 inputs per target
///   blindswitch-dev fuzz --inputs 20000 --targets cdr,mcap
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct FuzzArgs {
    /// Inputs per target.
    #[arg(long, default_value_t = 1_000_000)]
    pub inputs: u64,
    /// Targets to run (default: all): cdr, control-json, protocol-toml, profile-toml, model,
    /// model-meta, mcap, can-frame, cannelloni, candump, xela, taxel-map-toml, catalog-toml,
    /// http-host, dashboard-path.
    #[arg(long, value_delimiter = ',')]
    pub targets: Vec<String>,
    /// Seed of the input stream.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where inputs that panicked a decoder are saved.
    #[arg(long, default_value = "fuzz-crashes")]
    pub crashes: PathBuf,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// What one target's run found: inputs fed, accepted, panicked (saved), inputs per second,
/// the slowest single input in milliseconds.
#[derive(Debug, Clone, serde::Serialize)]
struct TargetReport {
    target: &'static str,
    inputs: u64,
    accepted: u64,
    panics: u64,
    per_s: f64,
    slowest_ms: f64,
}

/// A decoder run on one input: true if it accepted it.
type Decode = Box<dyn Fn(&[u8]) -> bool>;

/// One decoder under test and the valid inputs its mutations start from.
struct Target {
    name: &'static str,
    seeds: Vec<Vec<u8>>,
    decode: Decode,
}

pub fn run(args: FuzzArgs) -> anyhow::Result<()> {
    let targets = targets(Path::new("."))?;
    let known: Vec<&str> = targets.iter().map(|t| t.name).collect();
    for t in &args.targets {
        if !known.contains(&t.as_str()) {
            anyhow::bail!("--targets: {t:?} is not a target (known: {})", known.join(", "));
        }
    }
    let chosen: Vec<&Target> = targets
        .iter()
        .filter(|t| args.targets.is_empty() || args.targets.iter().any(|a| a == t.name))
        .collect();
    let mut reports = Vec::new();
    for target in chosen {
        let bar =
            blindswitch_rig::progress::bar(usize::try_from(args.inputs).unwrap_or(usize::MAX), target.name);
        let report = fuzz(target, args.inputs, args.seed, &args.crashes, |n| bar.set_position(n))?;
        bar.finish_and_clear();
        if !args.json {
            print_row(&report, reports.is_empty());
        }
        reports.push(report);
    }
    let peak_mb = peak_rss_mb();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"targets": reports, "peak_rss_mb": peak_mb}))?
        );
    } else {
        println!("peak resident memory of the whole run: {peak_mb:.0} MB");
    }
    let panics: u64 = reports.iter().map(|r| r.panics).sum();
    if panics > 0 {
        anyhow::bail!("{panics} inputs panicked a decoder; they are in {}", args.crashes.display());
    }
    Ok(())
}

fn print_row(r: &TargetReport, header: bool) {
    if header {
        println!("target          inputs     accepted   panics  inputs/s    slowest ms");
    }
    println!(
        "{:<15} {:>9} {:>10} {:>8} {:>10.0} {:>12.3}",
        r.target, r.inputs, r.accepted, r.panics, r.per_s, r.slowest_ms
    );
}

/// Feeds `target` `inputs` inputs from the stream of `seed`; `progress` is told how many so far.
fn fuzz(
    target: &Target,
    inputs: u64,
    seed: u64,
    crashes: &Path,
    mut progress: impl FnMut(u64),
) -> anyhow::Result<TargetReport> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ fnv(target.name));
    let mut report =
        TargetReport { target: target.name, inputs, accepted: 0, panics: 0, per_s: 0.0, slowest_ms: 0.0 };
    // A panic is the finding, not noise: keep the default hook from printing each one.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let started = Instant::now();
    let mut slowest = Duration::ZERO;
    let mut input = Vec::new();
    for i in 0..inputs {
        next_input(&mut rng, &target.seeds, &mut input);
        let t0 = Instant::now();
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| (target.decode)(&input)));
        slowest = slowest.max(t0.elapsed());
        match outcome {
            Ok(true) => report.accepted += 1,
            Ok(false) => {}
            Err(_) => {
                report.panics += 1;
                std::fs::create_dir_all(crashes)
                    .with_context(|| format!("cannot create {}", crashes.display()))?;
                let path = crashes.join(format!("{}-{i}.bin", target.name));
                std::fs::write(&path, &input).with_context(|| format!("cannot write {}", path.display()))?;
            }
        }
        if i % 4096 == 0 {
            progress(i);
        }
    }
    std::panic::set_hook(hook);
    report.per_s = inputs as f64 / started.elapsed().as_secs_f64();
    report.slowest_ms = slowest.as_secs_f64() * 1e3;
    Ok(report)
}

/// Edge values a length or count field is tried with.
const EDGES: [u32; 8] = [0, 1, 0x7f, 0x80, 0xff, 0xffff, 0x7fff_ffff, 0xffff_ffff];

/// A random input (one in eight) or a seed mutated one to four times.
fn next_input(rng: &mut ChaCha8Rng, seeds: &[Vec<u8>], out: &mut Vec<u8>) {
    out.clear();
    if seeds.is_empty() || rng.random_ratio(1, 8) {
        let len = rng.random_range(0..512);
        out.resize(len, 0);
        rng.fill_bytes(out);
        return;
    }
    out.extend_from_slice(&seeds[rng.random_range(0..seeds.len())]);
    for _ in 0..rng.random_range(1..=4) {
        let len = out.len();
        match rng.random_range(0..6) {
            0 if len > 0 => {
                let at = rng.random_range(0..len);
                out[at] ^= 1 << rng.random_range(0..8);
            }
            1 if len > 0 => {
                let at = rng.random_range(0..len);
                out[at] = EDGES[rng.random_range(0..EDGES.len())] as u8;
            }
            2 if len >= 4 => {
                let at = rng.random_range(0..=len - 4);
                let v = EDGES[rng.random_range(0..EDGES.len())];
                out[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            3 if len > 0 => out.truncate(rng.random_range(0..len)),
            4 => {
                let at = rng.random_range(0..=len);
                let mut extra = vec![0u8; rng.random_range(1..16)];
                rng.fill_bytes(&mut extra);
                out.splice(at..at, extra);
            }
            _ if len > 1 => {
                // A slice of the input repeated elsewhere in it (a duplicated record or field).
                let a = rng.random_range(0..len);
                let b = rng.random_range(a..len.min(a + 64));
                let at = rng.random_range(0..=len);
                let copy = out[a..=b].to_vec();
                out.splice(at..at, copy);
            }
            _ => {}
        }
    }
}

fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("VmHWM:")).map(str::to_owned))
        .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
        .map_or(0.0, |kb| kb / 1024.0)
}

fn text(bytes: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(bytes)
}

fn message_seeds() -> anyhow::Result<Vec<Vec<u8>>> {
    fn one<M: Message>(m: &M) -> anyhow::Result<Vec<u8>> {
        Ok(encode(m)?)
    }
    let source = "sim0/world".to_owned();
    Ok(vec![
        one(&HandState { source: source.clone(), ..Default::default() })?,
        one(&HandCommand { source: source.clone(), ..Default::default() })?,
        one(&TactileFrame { source: source.clone(), ..Default::default() })?,
        one(&TactileFeatures {
            source: source.clone(),
            encoder_model: "variant-i@abc".into(),
            ..Default::default()
        })?,
        one(&PolicyOutput {
            source: source.clone(),
            predicted: vec![0.5; 52],
            hidden: vec![0.1; 100],
            ..Default::default()
        })?,
        one(&WorldState { source: source.clone(), ..Default::default() })?,
        one(&TrialEvent { source: source.clone(), detail: "{\"a\":1}".into(), ..Default::default() })?,
        one(&TeacherState { source: source.clone(), ..Default::default() })?,
        one(&Ping { source: source.clone(), payload: vec![7; 64], ..Default::default() })?,
        one(&DeviceStatus { source, detail: "running".into(), ..Default::default() })?,
    ])
}

/// Every target, with its seeds (the shipped files are read from the repository at `root`).
fn targets(root: &Path) -> anyhow::Result<Vec<Target>> {
    let read = |p: &str| {
        std::fs::read(root.join(p)).with_context(|| format!("cannot read {p} (run from the repository)"))
    };
    let control = [
        r#"{"object":"trained-a","slide_offset_m":0.0075,"seed":7}"#,
        r#"{"start_ns":100000000,"trial_id":"variant-i-2026-12-17T131635Z-000"}"#,
        r#"{"model_id":"variant-i@a8e71c4f2215","model_name":"variant-i","variant":"I"}"#,
        r#"{"protocol_toml":"name = \"x\"","protocol_origin":"x.toml"}"#,
        r#"{"verdict":"not-opened"}"#,
    ];
    let cdr_types: Vec<&'static str> = blindswitch_schemas::ALL_TYPES.iter().map(|t| t.name).collect();
    let can_seeds = {
        use blindswitch_allegro_can::protocol::Message as M;
        let frames = [
            M::Position { finger: 0, counts: [100, -200, 300, -400] },
            M::Temperature { finger: 2, celsius: 31 },
        ];
        let mut seeds = Vec::new();
        for m in frames {
            if let Ok(f) = m.encode(0) {
                let mut b = f.id().to_le_bytes().to_vec();
                b.push(f.payload().len() as u8);
                b.extend_from_slice(f.payload());
                seeds.push(b);
            }
        }
        seeds
    };
    let cannelloni_seeds: Vec<Vec<u8>> = {
        let frames: Vec<blindswitch_can::Frame> =
            [(0x40u16, &[1u8, 2, 3, 4, 5, 6, 7, 8][..]), (0x600, &[0u8; 0][..])]
                .iter()
                .filter_map(|(id, data)| blindswitch_can::Frame::data(*id, data).ok())
                .collect();
        vec![blindswitch_can::cannelloni::encode(3, &frames)]
    };
    let xela_seeds: Vec<Vec<u8>> = {
        use blindswitch_xela::{encode as xela_encode, welcome, Format, SensorReading};
        let sensors: Vec<SensorReading> = (1..=3)
            .map(|n| SensorReading {
                id: n.to_string(),
                model: "uSPa46".into(),
                taxels: 16,
                values: (0..48).map(|v| 32000 + v).collect(),
            })
            .collect();
        [Format::Hex, Format::Integers, Format::HexAndIntegers]
            .into_iter()
            .map(|f| xela_encode(9, 1.5, &sensors, f).into_bytes())
            .chain(std::iter::once(welcome().into_bytes()))
            .collect()
    };
    let recording = small_recording()?;
    let model = small_model(&root.join(blindswitch_model::VARIANT_I))?;
    let (model_meta, model_tensors) = split_model(&model)?;
    // A recordings folder with a recording in it, and beside it a file a record might name
    // through `..` or a symbolic link.
    let jail = tempfile::tempdir()?;
    std::fs::create_dir_all(jail.path().join("recordings"))?;
    std::fs::write(jail.path().join("recordings/a.mcap"), b"in")?;
    std::fs::write(jail.path().join("outside.mcap"), b"out")?;
    std::os::unix::fs::symlink(jail.path().join("outside.mcap"), jail.path().join("recordings/link.mcap"))?;
    Ok(vec![
        Target {
            name: "cdr",
            seeds: message_seeds()?,
            // Every payload is tried as every type, as a subscriber of a wrong-typed topic would.
            decode: Box::new(move |b| {
                cdr_types.iter().fold(false, |ok, t| AnyMessage::decode(t, b).is_ok() | ok)
            }),
        },
        Target {
            name: "control-json",
            seeds: control.iter().map(|s| s.as_bytes().to_vec()).collect(),
            decode: Box::new(|b| {
                serde_json::from_slice::<ResetRequest>(b).is_ok()
                    | serde_json::from_slice::<TrialStart>(b).is_ok()
                    | serde_json::from_slice::<TrialAck>(b).is_ok()
                    | serde_json::from_slice::<RunRequest>(b).is_ok()
                    | serde_json::from_slice::<JudgeRequest>(b).is_ok()
                    | serde_json::from_slice::<TrialRecord>(b).is_ok()
            }),
        },
        Target {
            name: "protocol-toml",
            seeds: vec![read("deploy/protocols/smoke.toml")?, read("deploy/protocols/paper.toml")?],
            decode: Box::new(|b| {
                blindswitch_supervisor::protocol::Protocol::parse(&text(b), "fuzz.toml").is_ok()
            }),
        },
        Target {
            name: "profile-toml",
            seeds: vec![read("deploy/rigs/sim.toml")?, read("deploy/rigs/real.toml")?],
            decode: Box::new(|b| blindswitch_bus::RigProfile::parse("fuzz.toml", &text(b)).is_ok()),
        },
        Target {
            name: "model",
            seeds: vec![model],
            decode: Box::new(|b| {
                blindswitch_model::Model::from_bytes(Path::new("fuzz.safetensors"), b).is_ok()
            }),
        },
        Target {
            // The model's metadata JSON mutated as text (digits, brackets, names), then put back
            // into a file with the small model's tensors: the description checked against them
            // before anything is allocated.
            name: "model-meta",
            seeds: vec![model_meta.clone()],
            decode: Box::new(move |b| {
                let Ok(file) = with_metadata(&model_tensors, &text(b)) else { return false };
                blindswitch_model::Model::from_bytes(Path::new("fuzz.safetensors"), &file).is_ok()
            }),
        },
        Target {
            name: "http-host",
            seeds: vec![
                b"127.0.0.1:8080".to_vec(),
                b"[::1]:8080".to_vec(),
                b"rig.lab.example".to_vec(),
                b"GET / HTTP/1.1\r\nHost: x\r\nOrigin: https://app.foxglove.dev\r\n\r\n".to_vec(),
            ],
            decode: Box::new(|b| {
                let t = text(b);
                let hosts = blindswitch_observe::dashboard::AllowedHosts(vec!["rig.lab.example".into()]);
                let origins = blindswitch_observe::foxglove::Origins(vec!["https://lab.example".into()]);
                let origin = blindswitch_observe::foxglove::origin_of(&t);
                hosts.allows(Some(&t)) | origins.allows(origin) | origins.allows(Some(&t))
            }),
        },
        Target {
            // A record's recording path: any path served must lie under the recordings folder.
            name: "dashboard-path",
            seeds: vec![
                format!("{}/a.mcap", jail.path().join("recordings").display()).into_bytes(),
                format!("{}/recordings/../outside.mcap", jail.path().display()).into_bytes(),
                format!("{}/recordings/link.mcap", jail.path().display()).into_bytes(),
                b"/etc/passwd".to_vec(),
            ],
            decode: {
                let root = jail.path().join("recordings");
                let canonical = std::fs::canonicalize(&root)?;
                Box::new(move |b| {
                    // The folder lives as long as the target.
                    let _alive = &jail;
                    match blindswitch_observe::dashboard::confined_recording(&root, &text(b)) {
                        Ok(path) => {
                            assert!(
                                path.starts_with(&canonical),
                                "served {} from outside {}",
                                path.display(),
                                canonical.display()
                            );
                            true
                        }
                        Err(_) => false,
                    }
                })
            },
        },
        Target {
            name: "mcap",
            seeds: vec![recording],
            decode: Box::new(|b| blindswitch_recording::read_bytes(Path::new("fuzz.mcap"), b).is_ok()),
        },
        Target {
            name: "can-frame",
            seeds: can_seeds,
            decode: Box::new(|b| {
                let [lo, hi, len, data @ ..] = b else { return false };
                let payload = &data[..data.len().min(usize::from(*len))];
                blindswitch_can::Frame::data(u16::from_le_bytes([*lo, *hi]), payload)
                    .is_ok_and(|f| blindswitch_allegro_can::protocol::Message::decode(&f, 0).is_ok())
            }),
        },
        Target {
            name: "cannelloni",
            seeds: cannelloni_seeds,
            decode: Box::new(|b| blindswitch_can::cannelloni::decode(b).is_ok()),
        },
        Target {
            name: "candump",
            seeds: vec![
                b"(1702560000.000100) can0 040#0102030405060708\n(1702560000.000200) can0 600#R\n".to_vec()
            ],
            decode: Box::new(|b| blindswitch_can::candump::parse_log(&text(b)).is_ok()),
        },
        Target {
            name: "xela",
            seeds: xela_seeds,
            decode: Box::new(|b| blindswitch_xela::parse(&text(b)).is_ok()),
        },
        Target {
            name: "taxel-map-toml",
            seeds: vec![read("deploy/tactile/allegro-uskin.toml")?],
            decode: Box::new(|b| blindswitch_xela::TaxelMap::parse(&text(b), "fuzz.toml").is_ok()),
        },
        Target {
            name: "catalog-toml",
            seeds: vec![read("deploy/objects/catalog.toml")?],
            decode: Box::new(|b| blindswitch_sim::Catalog::parse("fuzz.toml", &text(b)).is_ok()),
        },
    ])
}

/// A tensor of a model file: name, shape, little-endian bytes.
type Tensor = (String, Vec<usize>, Vec<u8>);

/// A model file's metadata JSON and its tensors.
fn split_model(file: &[u8]) -> anyhow::Result<(Vec<u8>, Vec<Tensor>)> {
    let (_, header) = safetensors::SafeTensors::read_metadata(file)?;
    let meta = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get(blindswitch_model::file::METADATA_KEY))
        .context("the small model has no metadata")?
        .clone();
    let st = safetensors::SafeTensors::deserialize(file)?;
    let tensors = st.tensors().into_iter().map(|(n, v)| (n, v.shape().to_vec(), v.data().to_vec())).collect();
    Ok((meta.into_bytes(), tensors))
}

/// A model file of these tensors with `meta` as its description.
fn with_metadata(tensors: &[Tensor], meta: &str) -> anyhow::Result<Vec<u8>> {
    let views = tensors
        .iter()
        .map(|(n, shape, data)| {
            Ok((
                n.clone(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), data)?,
            ))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let md = std::collections::HashMap::from([(
        blindswitch_model::file::METADATA_KEY.to_owned(),
        meta.to_owned(),
    )]);
    Ok(safetensors::serialize(views, Some(md))?)
}

/// A model file of the shipped format with small layers, so a mutated copy is cheap to read.
fn small_model(shipped: &Path) -> anyhow::Result<Vec<u8>> {
    let shipped = blindswitch_model::Model::load(shipped)
        .with_context(|| format!("cannot read {} (run from the repository)", shipped.display()))?;
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("small.safetensors");
    let mut meta = shipped.meta.clone();
    meta.lstm.hidden = 4;
    meta.lstm.attention_hidden = 2;
    meta.ae_whole.hidden = vec![4];
    meta.ae_thumb.hidden = vec![4];
    use blindswitch_model::file::{THUMB, WHOLE};
    use blindswitch_model::{AttnLstm, Autoencoder};
    let model = blindswitch_model::Model {
        whole: Autoencoder::init(meta.ae_whole.clone(), WHOLE, 1).encoder_only(WHOLE),
        thumb: Autoencoder::init(meta.ae_thumb.clone(), THUMB, 2).encoder_only(THUMB),
        lstm: AttnLstm::new(meta.lstm.clone(), meta.lstm.init(0)),
        meta,
    };
    model.save(&path)?;
    Ok(std::fs::read(&path)?)
}

/// A recording of a few messages, written by the recorder's writer.
fn small_recording() -> anyhow::Result<Vec<u8>> {
    use blindswitch_recording::{RecordingWriter, WriterOptions};
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("small.mcap");
    let mut w = RecordingWriter::create(&path, &WriterOptions { chunk_bytes: 512, ..Default::default() })?;
    for (i, payload) in message_seeds()?.iter().enumerate().take(4) {
        let ty = blindswitch_schemas::ALL_TYPES[i];
        // Channel names of no rig: the reader takes any, and these are not bus keys.
        w.write(&format!("fuzz/t{i}"), ty, i as u64, i as u64, payload)?;
    }
    w.finish()?;
    Ok(std::fs::read(&path)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_decoder_survives_a_short_run_of_random_and_mutated_inputs() {
        // `cargo test` runs in the crate's folder: the shipped files are two up.
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let crashes = tempfile::tempdir().unwrap();
        for target in targets(&root).unwrap() {
            let seeds_ok = target.seeds.iter().filter(|s| (target.decode)(s)).count();
            assert!(seeds_ok > 0, "{}: no seed decodes, so mutations test nothing", target.name);
            let r = fuzz(&target, 3000, 1, crashes.path(), |_| {}).unwrap();
            assert_eq!(r.panics, 0, "{}: inputs in {}", target.name, crashes.path().display());
            assert!(
                r.accepted < r.inputs,
                "{}: every input accepted: the decoder checks nothing",
                target.name
            );
        }
    }
}
