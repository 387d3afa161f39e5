//! The Rust types and the `.msg` files are two spellings of one contract. These tests fail when
//! they drift apart, and pin the codec's behaviour on bad input.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_schemas::msgdef::{self, ArrayShape};
use blindswitch_schemas::*;
use serde_reflection::{ContainerFormat, Format, Samples, Tracer, TracerConfig};

/// Traces one sample value of a message type and returns its format.
type TraceFn = Box<dyn Fn(&mut Tracer, &mut Samples) -> Format>;

/// One value of every message type, with non-empty sequences so the tracer sees their items.
fn samples() -> Vec<(MessageType, TraceFn)> {
    fn entry<M: Message + Clone>(value: M) -> (MessageType, TraceFn) {
        (
            MessageType::of::<M>(),
            Box::new(move |tracer, samples| tracer.trace_value(samples, &value).unwrap().0),
        )
    }
    vec![
        entry(HandState::default()),
        entry(HandCommand::default()),
        entry(TactileFrame::default()),
        entry(TactileFeatures::default()),
        entry(PolicyOutput { predicted: vec![0.5], hidden: vec![0.1], ..Default::default() }),
        entry(WorldState::default()),
        entry(TrialEvent::default()),
        entry(TeacherState::default()),
        entry(Ping { payload: vec![1], ..Default::default() }),
        entry(DeviceStatus::default()),
    ]
}

fn msg_format(primitive: &str) -> Format {
    match primitive {
        "bool" => Format::Bool,
        "uint8" => Format::U8,
        "int8" => Format::I8,
        "uint16" => Format::U16,
        "int16" => Format::I16,
        "uint32" => Format::U32,
        "int32" => Format::I32,
        "uint64" => Format::U64,
        "int64" => Format::I64,
        "float32" => Format::F32,
        "float64" => Format::F64,
        "string" => Format::Str,
        other => panic!("unmapped primitive {other}"),
    }
}

#[test]
fn every_rust_type_matches_its_msg_file_field_by_field() {
    let all = samples();
    assert_eq!(all.len(), ALL_TYPES.len(), "a message type has no sample here");
    for (ty, trace) in all {
        let mut tracer = Tracer::new(TracerConfig::default());
        let mut samples = Samples::new();
        trace(&mut tracer, &mut samples);
        let registry = tracer.registry().unwrap();
        let Some(ContainerFormat::Struct(fields)) = registry.get(ty.short_name()) else {
            panic!("{} did not trace as a struct", ty.name);
        };
        let def = msgdef::parse(ty.definition).unwrap_or_else(|e| panic!("{}: {e}", ty.name));
        let rust: Vec<(String, Format)> = fields
            .iter()
            .map(|f| {
                // Enums (serde_repr) travel as their u8 value.
                let format = match &f.value {
                    Format::TypeName(name) => match registry.get(name) {
                        Some(ContainerFormat::Enum(_)) | None => Format::U8,
                        _ => f.value.clone(),
                    },
                    // Byte buffers (serde_bytes) are `uint8[]` on the wire.
                    Format::Bytes => Format::Seq(Box::new(Format::U8)),
                    other => other.clone(),
                };
                (f.name.clone(), format)
            })
            .collect();
        let msg: Vec<(String, Format)> = def
            .fields
            .iter()
            .map(|f| {
                let item = msg_format(&f.primitive);
                let format = match f.array {
                    ArrayShape::Scalar => item,
                    ArrayShape::Fixed(size) => Format::TupleArray { content: Box::new(item), size },
                    ArrayShape::Unbounded => Format::Seq(Box::new(item)),
                };
                (f.name.clone(), format)
            })
            .collect();
        assert_eq!(rust, msg, "{} and its .msg file disagree", ty.name);
    }
}

/// The constants of a `.msg` definition, by name.
fn constants(definition: &str) -> std::collections::HashMap<String, String> {
    msgdef::parse(definition).unwrap().constants.into_iter().map(|c| (c.name, c.value)).collect()
}

/// Checks that each named constant of a `.msg` definition has its Rust enum's value.
fn assert_constants(definition: &str, expected: &[(&str, u8)]) {
    let found = constants(definition);
    for (name, value) in expected {
        assert_eq!(found.get(*name), Some(&value.to_string()), "{name}");
    }
}

#[test]
fn enum_constants_in_msg_files_match_the_rust_enums() {
    assert_constants(
        HandCommand::DEFINITION,
        &[
            ("MODE_POSITION", CommandMode::Position as u8),
            ("MODE_HOLD", CommandMode::Hold as u8),
            ("MODE_RELAX", CommandMode::Relax as u8),
        ],
    );
    assert_constants(
        TrialEvent::DEFINITION,
        &[
            ("KIND_RESET", TrialEventKind::Reset as u8),
            ("KIND_STARTED", TrialEventKind::Started as u8),
            ("KIND_OPENED", TrialEventKind::Opened as u8),
            ("KIND_AT_REST", TrialEventKind::AtRest as u8),
            ("KIND_FINISHED", TrialEventKind::Finished as u8),
            ("KIND_ABORTED", TrialEventKind::Aborted as u8),
            ("OUTCOME_NONE", TrialOutcome::None as u8),
            ("OUTCOME_COMPLETE", TrialOutcome::Complete as u8),
            ("OUTCOME_PARTIAL", TrialOutcome::Partial as u8),
            ("OUTCOME_FAILURE", TrialOutcome::Failure as u8),
            ("OUTCOME_ABORTED", TrialOutcome::Aborted as u8),
        ],
    );
    assert_constants(
        DeviceStatus::DEFINITION,
        &[
            ("STATE_OK", DeviceState::Ok as u8),
            ("STATE_STARTING", DeviceState::Starting as u8),
            ("STATE_HOLDING", DeviceState::Holding as u8),
            ("STATE_STALE", DeviceState::Stale as u8),
            ("STATE_FAULT", DeviceState::Fault as u8),
        ],
    );
    assert_constants(
        TeacherState::DEFINITION,
        &[
            ("SUBTASK_GRASP", SubTask::Grasp as u8),
            ("SUBTASK_OPEN", SubTask::Open as u8),
            ("SUBTASK_RETRACT", SubTask::Retract as u8),
            ("SUBTASK_SLIDE", SubTask::Slide as u8),
            ("SUBTASK_DONE", SubTask::Done as u8),
        ],
    );
}

fn tactile_frame() -> TactileFrame {
    let mut frame =
        TactileFrame { stamp_ns: 10_000_000, seq: 3, source: "sim0/tactile".into(), ..Default::default() };
    for (i, v) in frame.raw.iter_mut().enumerate() {
        *v = 32_000 + i as u16;
    }
    frame.fresh[4] = true;
    frame
}

#[test]
fn a_tactile_frame_round_trips_with_the_ros2_header_and_layout() {
    let frame = tactile_frame();
    let bytes = encode(&frame).unwrap();
    assert_eq!(&bytes[..4], &CDR_LE_HEADER);
    // header + u64 + u32 + string(4 + 13 incl. NUL) + 18 bools + pad to 2 + 1104 * u16
    let source_end = 4 + 8 + 4 + 4 + 13;
    let raw_start = source_end + 18 + (source_end + 18 - 4) % 2;
    assert_eq!(bytes.len(), raw_start + 2 * 1104);
    assert_eq!(u16::from_le_bytes([bytes[raw_start], bytes[raw_start + 1]]), 32_000);
    assert_eq!(decode::<TactileFrame>(&bytes).unwrap(), frame);
}

#[test]
fn a_1103_value_tactile_frame_is_a_typed_error_naming_the_field() {
    let mut bytes = encode(&tactile_frame()).unwrap();
    bytes.truncate(bytes.len() - 2);
    let err = decode::<TactileFrame>(&bytes).unwrap_err();
    match &err {
        DecodeError::Truncated { type_name, field, .. } => {
            assert_eq!(*type_name, TactileFrame::TYPE_NAME);
            assert_eq!(field, "raw[1103]");
        }
        other => panic!("expected Truncated, got {other:?}"),
    }
    assert!(err.to_string().contains("raw[1103]"));
}

#[test]
fn truncated_buffers_are_errors_at_every_length() {
    let bytes = encode(&HandState { source: "sim0/hand".into(), ..Default::default() }).unwrap();
    for len in 0..bytes.len() {
        assert!(decode::<HandState>(&bytes[..len]).is_err(), "accepted {len} of {} bytes", bytes.len());
    }
}

#[test]
fn a_message_of_another_type_is_refused() {
    let command = encode(&HandCommand { source: "sim0/policy".into(), ..Default::default() }).unwrap();
    assert!(decode::<HandState>(&command).is_err());
    let state = encode(&HandState::default()).unwrap();
    let err = decode::<HandCommand>(&state).unwrap_err();
    assert!(matches!(err, DecodeError::TrailingBytes { .. }), "{err:?}");
}

#[test]
fn trailing_alignment_padding_is_accepted_but_extra_bytes_are_not() {
    let mut bytes = encode(&WorldState { opened: true, ..Default::default() }).unwrap();
    bytes.extend_from_slice(&[0, 0, 0]);
    assert!(decode::<WorldState>(&bytes).unwrap().opened);
    bytes.push(0);
    assert!(matches!(decode::<WorldState>(&bytes), Err(DecodeError::TrailingBytes { extra: 4, .. })));
}

#[test]
fn bad_header_bad_enum_and_bad_bool_are_invalid() {
    let mut bytes = encode(&HandCommand::default()).unwrap();
    bytes[1] = 0x00; // big-endian CDR
    assert!(matches!(decode::<HandCommand>(&bytes), Err(DecodeError::BadHeader { .. })));

    let mut bytes = encode(&HandCommand::default()).unwrap();
    let mode_at = 4 + 8 + 4 + 4 + 1; // header, stamp, seq, empty string (len + NUL)
    bytes[mode_at] = 7;
    match decode::<HandCommand>(&bytes) {
        Err(DecodeError::Invalid { field, .. }) => assert_eq!(field, "mode"),
        other => panic!("expected Invalid mode, got {other:?}"),
    }

    let mut bytes = encode(&WorldState::default()).unwrap();
    // The byte of `opened`: where the encoding of a world with the lid open differs.
    let open = encode(&WorldState { opened: true, ..Default::default() }).unwrap();
    let at = bytes.iter().zip(&open).position(|(a, b)| a != b).unwrap();
    bytes[at] = 2;
    match decode::<WorldState>(&bytes) {
        Err(DecodeError::Invalid { field, .. }) => assert_eq!(field, "opened"),
        other => panic!("expected Invalid opened, got {other:?}"),
    }
}

#[test]
fn a_nan_joint_target_is_invalid_and_an_infinite_one_is_left_to_the_clamp() {
    let mut command = HandCommand::default();
    command.target_rad[3] = f64::NAN;
    match decode::<HandCommand>(&encode(&command).unwrap()) {
        Err(DecodeError::Invalid { field, reason, .. }) => {
            assert_eq!(field, "target_rad[3]");
            assert!(reason.contains("NaN"), "{reason}");
        }
        other => panic!("expected Invalid target_rad[3], got {other:?}"),
    }
    command.target_rad[3] = f64::INFINITY;
    command.target_rad[5] = -1e300;
    assert_eq!(decode::<HandCommand>(&encode(&command).unwrap()).unwrap(), command);
}

#[test]
fn a_non_finite_effort_is_invalid_and_a_finite_one_round_trips() {
    let mut command = HandCommand::default();
    command.effort[13] = 0.25;
    assert_eq!(decode::<HandCommand>(&encode(&command).unwrap()).unwrap(), command);
    for bad in [f64::NAN, f64::INFINITY] {
        command.effort[13] = bad;
        match decode::<HandCommand>(&encode(&command).unwrap()) {
            Err(DecodeError::Invalid { field, .. }) => assert_eq!(field, "effort[13]"),
            other => panic!("expected Invalid effort[13] for {bad}, got {other:?}"),
        }
    }
    // A JSON command without the field (one written for pure position control) has none.
    let json = r#"{"stamp_ns":0,"seq":0,"source":"","mode":0,"target_rad":[0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5,0.5]}"#;
    match AnyMessage::from_json(HandCommand::TYPE_NAME, json).unwrap() {
        AnyMessage::HandCommand(c) => assert_eq!(c.effort, [0.0; 16]),
        other => panic!("expected a HandCommand, got {other:?}"),
    }
    // ... and a CDR payload without it (the layout before the field) is refused, not defaulted.
    let mut short = encode(&HandCommand::default()).unwrap();
    short.truncate(short.len() - 16 * 8);
    assert!(matches!(decode::<HandCommand>(&short), Err(DecodeError::Truncated { .. })));
}

#[test]
fn any_message_decodes_by_name_and_builds_from_json() {
    let bytes = encode(&HandState { seq: 9, ..Default::default() }).unwrap();
    let any = AnyMessage::decode("HandState", &bytes).unwrap();
    assert_eq!(any.seq(), 9);
    assert_eq!(any.message_type().name, HandState::TYPE_NAME);
    assert!(matches!(AnyMessage::decode("Nope", &bytes), Err(DecodeError::UnknownType(_))));

    let json = serde_json::to_string(&any).unwrap();
    let back = AnyMessage::from_json("blindswitch_msgs/msg/HandState", &json).unwrap();
    assert_eq!(back, any);
    let err = AnyMessage::from_json("HandState", r#"{"stamp_ns": 1}"#).unwrap_err().to_string();
    assert!(err.contains("HandState"), "{err}");
    let short = r#"{"stamp_ns":0,"seq":0,"source":"","mode":0,"target_rad":[0.0]}"#;
    let err = AnyMessage::from_json("HandCommand", short).unwrap_err().to_string();
    assert!(err.contains("target_rad"), "{err}");
}

#[test]
fn the_python_package_carries_the_msg_files_as_they_are() {
    // python/blindswitch/msg/ is what `pip install ./python` ships: a copy, since a package
    // cannot take files from outside its folder. Kept byte-identical here.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let ours = root.join("msg");
    let theirs = root.join("../python/blindswitch/msg");
    let names = |dir: &std::path::Path| {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".msg"))
            .collect();
        v.sort();
        v
    };
    assert_eq!(names(&ours), names(&theirs), "cp schemas/msg/*.msg python/blindswitch/msg/");
    for name in names(&ours) {
        let a = std::fs::read(ours.join(&name)).unwrap();
        let b = std::fs::read(theirs.join(&name)).unwrap();
        assert!(a == b, "python/blindswitch/msg/{name} differs from schemas/msg/{name}: cp schemas/msg/*.msg python/blindswitch/msg/");
    }
}
