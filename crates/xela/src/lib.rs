//! The XELA server's messages, for uSkin on the Allegro Hand.
//!
//! The XELA server streams JSON over a WebSocket (default port 5000, about 100 Hz). The first
//! message is a welcome (`"message": "Welcome"`), skipped. A data message has `message` (a
//! sequence number), `time` (Unix seconds), `sensors` (how many), and one object per sensor
//! under the keys `"1"`, `"2"`, ...: `sensor` (its id), `model` (the Allegro skin reports
//! `XR23AHLCPP`, 368 taxels), `taxels`, and `data`, x y z per taxel: a comma-separated hex
//! string up to server 1.7.6, a list of integers from 1.7.7, a hex string again plus an
//! `integer` list in 1.8.0b. [`parse`] accepts every form and prefers `integer`; [`encode`]
//! writes each (the emulated skin speaks them, and the tests).
//!
//! [`TaxelMap`] places each sensor's taxels in the 368-taxel layout of the contract, from a
//! mapping file (`deploy/tactile/allegro-uskin.toml`).
#![warn(missing_docs)]

mod map;

use serde_json::{Map, Value};

pub use map::{Assembler, MapError, MappedFrame, SensorSpan, TaxelMap};

/// The Allegro Hand's uSkin model name.
pub const ALLEGRO_MODEL: &str = "XR23AHLCPP";

/// One sensor's reading in a message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorReading {
    /// The sensor's id (`sensor`, or its key when that is missing).
    pub id: String,
    /// Its model name.
    pub model: String,
    /// Its taxel count as the server states it.
    pub taxels: usize,
    /// Raw counts, x y z per taxel.
    pub values: Vec<u16>,
}

/// A message from the server.
#[derive(Debug, Clone, PartialEq)]
pub enum ServerMessage {
    /// The welcome a server sends first.
    Welcome,
    /// A frame of every sensor.
    Data {
        /// The server's sequence number.
        seq: u64,
        /// The server's time, in Unix seconds.
        time_s: f64,
        /// The sensors, in key order.
        sensors: Vec<SensorReading>,
    },
}

/// A message that is not a XELA server message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum XelaError {
    /// Not JSON, or not a JSON object.
    #[error("not a JSON object: {reason}")]
    NotJson {
        /// What the parser said.
        reason: String,
    },
    /// A field that must be there is missing or of the wrong type.
    #[error("field {field}: {reason}")]
    Field {
        /// The field's path, e.g. `1.data`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A sensor's data do not hold three values per taxel.
    #[error("sensor {sensor}: {got} values, expected {expected} (3 per taxel for {taxels} taxels)")]
    Count {
        /// The sensor.
        sensor: String,
        /// Values found.
        got: usize,
        /// Values expected.
        expected: usize,
        /// Its taxel count.
        taxels: usize,
    },
}

/// The data format of a server version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Up to server 1.7.6: `data` is comma-separated hex.
    Hex,
    /// Server 1.7.7: `data` is a list of integers.
    Integers,
    /// Server 1.8.0b: hex `data` plus an `integer` list.
    HexAndIntegers,
}

/// The most sensors a message may hold: more than a hand carries (the Allegro's uSkin is 18
/// patches on up to a dozen boards), and a bound on what a message can make a reader allocate.
pub const MAX_SENSORS: u64 = 64;
/// The most taxels one sensor may report: the whole layout of the contract.
pub const MAX_TAXELS: u64 = blindswitch_schemas::layout::TAXELS as u64;

/// Reads one text message of the server.
pub fn parse(text: &str) -> Result<ServerMessage, XelaError> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| XelaError::NotJson { reason: e.to_string() })?;
    let Value::Object(object) = value else {
        return Err(XelaError::NotJson { reason: "a JSON value that is not an object".into() });
    };
    let field =
        |name: &str, reason: &str| XelaError::Field { field: name.to_owned(), reason: reason.to_owned() };
    match object.get("message") {
        Some(Value::String(s)) if s.eq_ignore_ascii_case("welcome") => return Ok(ServerMessage::Welcome),
        Some(Value::Number(_)) => {}
        Some(_) => return Err(field("message", "neither \"Welcome\" nor a sequence number")),
        None => return Err(field("message", "missing")),
    }
    let seq = object
        .get("message")
        .and_then(Value::as_u64)
        .ok_or_else(|| field("message", "not a sequence number"))?;
    let time_s = object.get("time").and_then(Value::as_f64).unwrap_or(0.0);
    let count = object
        .get("sensors")
        .and_then(Value::as_u64)
        .ok_or_else(|| field("sensors", "missing or not a count"))?;
    if count > MAX_SENSORS {
        return Err(field("sensors", &format!("{count} sensors; a hand has at most {MAX_SENSORS}")));
    }
    let mut sensors = Vec::with_capacity(count as usize);
    for key in 1..=count {
        let key = key.to_string();
        let Some(Value::Object(sensor)) = object.get(&key) else {
            return Err(field(&key, &format!("missing: the message says {count} sensors")));
        };
        sensors.push(sensor_reading(&key, sensor)?);
    }
    Ok(ServerMessage::Data { seq, time_s, sensors })
}

fn sensor_reading(key: &str, sensor: &Map<String, Value>) -> Result<SensorReading, XelaError> {
    let field = |name: &str, reason: String| XelaError::Field { field: format!("{key}.{name}"), reason };
    let id = match sensor.get("sensor") {
        Some(Value::String(s)) => s.clone(),
        Some(Value::Number(n)) => n.to_string(),
        _ => key.to_owned(),
    };
    let model = sensor.get("model").and_then(Value::as_str).unwrap_or_default().to_owned();
    let taxels = sensor
        .get("taxels")
        .and_then(Value::as_u64)
        .ok_or_else(|| field("taxels", "missing or not a count".into()))?;
    if taxels > MAX_TAXELS {
        return Err(field("taxels", format!("{taxels} taxels; a sensor has at most {MAX_TAXELS}")));
    }
    let taxels = taxels as usize;
    let values = match (sensor.get("integer"), sensor.get("data")) {
        (Some(list), _) => integers(list).map_err(|r| field("integer", r))?,
        (None, Some(Value::Array(_))) => integers(&sensor["data"]).map_err(|r| field("data", r))?,
        (None, Some(Value::String(text))) => hex(text).map_err(|r| field("data", r))?,
        (None, _) => return Err(field("data", "missing".into())),
    };
    if values.len() != 3 * taxels {
        return Err(XelaError::Count { sensor: id, got: values.len(), expected: 3 * taxels, taxels });
    }
    Ok(SensorReading { id, model, taxels, values })
}

fn integers(list: &Value) -> Result<Vec<u16>, String> {
    let Value::Array(items) = list else { return Err("not a list".into()) };
    items
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.as_u64()
                .and_then(|n| u16::try_from(n).ok())
                .ok_or_else(|| format!("value {i} ({v}) is not a 16-bit count"))
        })
        .collect()
}

fn hex(text: &str) -> Result<Vec<u16>, String> {
    text.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .enumerate()
        .map(|(i, t)| {
            let digits = t.trim_start_matches("0x").trim_start_matches("0X");
            u16::from_str_radix(digits, 16)
                .map_err(|_| format!("value {i} ({t:?}) is not a 16-bit hex count"))
        })
        .collect()
}

/// Writes a data message as a server of `format` does.
pub fn encode(seq: u64, time_s: f64, sensors: &[SensorReading], format: Format) -> String {
    let mut object = Map::new();
    object.insert("message".into(), seq.into());
    object.insert("time".into(), time_s.into());
    object.insert("sensors".into(), sensors.len().into());
    for (i, s) in sensors.iter().enumerate() {
        let mut sensor = Map::new();
        sensor.insert("sensor".into(), s.id.clone().into());
        sensor.insert("model".into(), s.model.clone().into());
        sensor.insert("taxels".into(), s.taxels.into());
        let hex = || Value::String(s.values.iter().map(|v| format!("{v:04X}")).collect::<Vec<_>>().join(","));
        let ints = || Value::Array(s.values.iter().map(|&v| Value::from(v)).collect());
        match format {
            Format::Hex => {
                sensor.insert("data".into(), hex());
            }
            Format::Integers => {
                sensor.insert("data".into(), ints());
            }
            Format::HexAndIntegers => {
                sensor.insert("data".into(), hex());
                sensor.insert("integer".into(), ints());
            }
        }
        object.insert((i + 1).to_string(), Value::Object(sensor));
    }
    Value::Object(object).to_string()
}

/// The welcome a server sends first.
pub fn welcome() -> String {
    r#"{"message": "Welcome", "sensors": 1}"#.to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_welcome_is_recognised() {
        assert_eq!(parse(r#"{"message":"Welcome","version":"1.7.6"}"#), Ok(ServerMessage::Welcome));
    }

    #[test]
    fn every_server_versions_data_format_reads_the_same_counts() {
        // Written by hand from the formats: one 2-taxel sensor, counts x y z per taxel.
        let v176 = r#"{"message": 5, "time": 1702800000.25, "sensors": 1,
            "1": {"sensor": "1", "model": "uSPa44", "taxels": 2, "data": "7EF4,7F00,9088,0001,FFFF,8000"}}"#;
        let v177 = r#"{"message": 5, "time": 1702800000.25, "sensors": 1,
            "1": {"sensor": "1", "model": "uSPa44", "taxels": 2, "data": [32500, 32512, 37000, 1, 65535, 32768]}}"#;
        let v180 = r#"{"message": 5, "time": 1702800000.25, "sensors": 1,
            "1": {"sensor": "1", "model": "uSPa44", "taxels": 2, "data": "0000,0000,0000,0000,0000,0000",
                  "integer": [32500, 32512, 37000, 1, 65535, 32768], "calibrated": [0.0, 0.0, 0.1, 0.0, 0.0, 0.0], "temp": [300.1, 300.2]}}"#;
        let want = vec![32500, 32512, 37000, 1, 65535, 32768];
        for text in [v176, v177, v180] {
            let Ok(ServerMessage::Data { seq, time_s, sensors }) = parse(text) else { panic!("{text}") };
            assert_eq!((seq, time_s), (5, 1702800000.25));
            assert_eq!(sensors[0].values, want, "{text}");
            assert_eq!(sensors[0].id, "1");
        }
    }

    #[test]
    fn what_encode_writes_parses_back_in_every_format() {
        let s = SensorReading {
            id: "1".into(),
            model: ALLEGRO_MODEL.into(),
            taxels: 2,
            values: vec![1, 2, 3, 4, 5, 65535],
        };
        for format in [Format::Hex, Format::Integers, Format::HexAndIntegers] {
            let text = encode(9, 1.5, std::slice::from_ref(&s), format);
            assert_eq!(
                parse(&text),
                Ok(ServerMessage::Data { seq: 9, time_s: 1.5, sensors: vec![s.clone()] }),
                "{text}"
            );
        }
    }

    #[test]
    fn bad_messages_are_errors_that_name_the_field() {
        assert!(matches!(parse("not json"), Err(XelaError::NotJson { .. })));
        assert!(matches!(parse("[1,2]"), Err(XelaError::NotJson { .. })));
        let e = parse(r#"{"message": 1, "sensors": 1000000000000, "1": {"taxels": 1, "data": [1,2,3]}}"#)
            .unwrap_err();
        assert!(e.to_string().contains("1000000000000 sensors"), "{e}");
        let e = parse(&format!(
            r#"{{"message": 1, "sensors": {}, "1": {{"taxels": 1, "data": [1,2,3]}}}}"#,
            u64::MAX
        ))
        .unwrap_err();
        assert!(e.to_string().starts_with("field sensors"), "{e}");
        let e = parse(&format!(
            r#"{{"message": 1, "sensors": 1, "1": {{"taxels": {}, "data": [1,2,3]}}}}"#,
            u64::MAX
        ))
        .unwrap_err();
        assert!(e.to_string().starts_with("field 1.taxels"), "{e}");
        let e = parse(r#"{"message": 1, "sensors": 2, "1": {"taxels": 1, "data": [1,2,3]}}"#).unwrap_err();
        assert_eq!(e.to_string(), "field 2: missing: the message says 2 sensors");
        let e = parse(r#"{"message": 1, "sensors": 1, "1": {"sensor": "7", "taxels": 2, "data": [1,2,3]}}"#)
            .unwrap_err();
        assert_eq!(e.to_string(), "sensor 7: 3 values, expected 6 (3 per taxel for 2 taxels)");
        let e = parse(r#"{"message": 1, "sensors": 1, "1": {"taxels": 1, "data": "12,XY,3"}}"#).unwrap_err();
        assert_eq!(e.to_string(), "field 1.data: value 1 (\"XY\") is not a 16-bit hex count");
        let e =
            parse(r#"{"message": 1, "sensors": 1, "1": {"taxels": 1, "data": [1, 70000, 3]}}"#).unwrap_err();
        assert!(e.to_string().contains("value 1 (70000) is not a 16-bit count"), "{e}");
    }
}
