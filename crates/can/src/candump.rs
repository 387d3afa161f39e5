//! The `candump -l` log format of can-utils, one frame per line:
//! `(1702800000.123456) can0 204#E803D0070000FFFF`, `ID#R` (or `ID#R8`) for a remote request.
//! `canplayer` replays such a file onto a bus, and so does `blindswitch can replay`.

use crate::{Frame, FrameError};

/// A line of a log: when, on which interface, what.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLine {
    /// Time of the frame, in nanoseconds (Unix time when recorded live).
    pub stamp_ns: u64,
    /// Interface name as written (`can0`).
    pub iface: String,
    /// The frame.
    pub frame: Frame,
}

/// A line that is not a classic-CAN `candump -l` line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("candump line {line}: {reason}: {text:?}")]
pub struct ParseError {
    /// 1-based line number.
    pub line: usize,
    /// What is wrong.
    pub reason: String,
    /// The line.
    pub text: String,
}

/// `ID#DATA` (or `ID#R`) of a frame, as candump writes it.
pub fn format_frame(frame: &Frame) -> String {
    let mut out = format!("{:03X}#", frame.id());
    if frame.is_remote() {
        out.push('R');
        if frame.dlc() > 0 {
            out.push_str(&frame.dlc().to_string());
        }
    } else {
        for b in frame.payload() {
            out.push_str(&format!("{b:02X}"));
        }
    }
    out
}

/// One log line, without the newline.
pub fn format_line(stamp_ns: u64, iface: &str, frame: &Frame) -> String {
    let secs = stamp_ns / 1_000_000_000;
    let micros = (stamp_ns % 1_000_000_000) / 1000;
    format!("({secs}.{micros:06}) {iface} {}", format_frame(frame))
}

/// Parses one log line (`line` is its 1-based number, for the error).
pub fn parse_line(text: &str, line: usize) -> Result<LogLine, ParseError> {
    let bad = |reason: &str| ParseError { line, reason: reason.to_owned(), text: text.to_owned() };
    let mut parts = text.split_whitespace();
    let (Some(time), Some(iface), Some(body), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad("expected (SECONDS.MICROS) IFACE ID#DATA"));
    };
    let stamp_ns = parse_time(time).ok_or_else(|| bad("the time is not (SECONDS.MICROS)"))?;
    let frame = parse_frame(body).map_err(|reason| bad(&reason))?;
    Ok(LogLine { stamp_ns, iface: iface.to_owned(), frame })
}

fn parse_time(text: &str) -> Option<u64> {
    let inner = text.strip_prefix('(')?.strip_suffix(')')?;
    let (secs, frac) = inner.split_once('.')?;
    if frac.is_empty() || frac.len() > 9 || !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = secs.parse().ok()?;
    let frac_ns: u64 = format!("{frac:0<9}").parse().ok()?;
    secs.checked_mul(1_000_000_000)?.checked_add(frac_ns)
}

/// Parses `ID#DATA` or `ID#R[DLC]`.
pub fn parse_frame(body: &str) -> Result<Frame, String> {
    let (id, data) = body.split_once('#').ok_or("no '#' between id and data")?;
    if data.starts_with('#') {
        return Err("a CAN FD frame (##); only classic CAN is supported".into());
    }
    if id.len() != 3 {
        return Err(format!("id {id:?}: only 3-digit (11-bit) ids are supported"));
    }
    let id = u16::from_str_radix(id, 16).map_err(|_| format!("id {id:?} is not hex"))?;
    let frame = if let Some(dlc) = data.strip_prefix('R') {
        let dlc =
            if dlc.is_empty() { 0 } else { dlc.parse::<u8>().map_err(|_| format!("RTR length {dlc:?}"))? };
        Frame::remote(id, dlc)
    } else {
        let data = data.replace('.', "");
        // Checked first: slicing by byte pairs needs ASCII, and from_str_radix alone takes "+f".
        if !data.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(format!("data {data:?} is not hex"));
        }
        if data.len() % 2 != 0 {
            return Err(format!("data {data:?} has an odd number of hex digits"));
        }
        let bytes = (0..data.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&data[i..i + 2], 16))
            .collect::<Result<Vec<u8>, _>>()
            .map_err(|_| format!("data {data:?} is not hex"))?;
        Frame::data(id, &bytes)
    };
    frame.map_err(|e: FrameError| e.to_string())
}

/// Parses a whole log; blank lines are skipped.
pub fn parse_log(text: &str) -> Result<Vec<LogLine>, ParseError> {
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| parse_line(l.trim(), i + 1))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_written_by_candump_parse() {
        let l = parse_line("(1436509052.249713) can0 044#2A366C2BBA", 1).unwrap();
        assert_eq!(l.stamp_ns, 1_436_509_052_249_713_000);
        assert_eq!(l.iface, "can0");
        assert_eq!(l.frame.id(), 0x44);
        assert_eq!(l.frame.payload(), &[0x2A, 0x36, 0x6C, 0x2B, 0xBA]);
        let rtr = parse_line("(0.000100) vcan0 200#R", 2).unwrap();
        assert!(rtr.frame.is_remote());
        assert_eq!(rtr.frame.dlc(), 0);
        assert_eq!(parse_line("(1.5) can0 100#", 3).unwrap().frame.payload(), &[] as &[u8]);
    }

    #[test]
    fn lines_round_trip() {
        for text in [
            "(1702800000.123456) can0 204#E803D0070000FFFF",
            "(0.000003) can1 200#R",
            "(5.000000) can0 280#R8",
        ] {
            let l = parse_line(text, 1).unwrap();
            assert_eq!(format_line(l.stamp_ns, &l.iface, &l.frame), text);
        }
    }

    #[test]
    fn bad_lines_are_refused_with_their_number_and_reason() {
        let e = parse_log("(1.0) can0 200#R\n\n(2.0) can0 12345678#00").unwrap_err();
        assert_eq!(e.line, 3);
        assert!(e.to_string().contains("only 3-digit (11-bit) ids"), "{e}");
        let e = parse_line("(1.0) can0 123#0102030405060708090A", 7).unwrap_err();
        assert!(e.to_string().contains("9 data bytes") || e.to_string().contains("10 data bytes"), "{e}");
        assert!(parse_line("1.0 can0 123#00", 1).is_err());
        assert!(parse_line("(1.0) can0 123##0011", 1).unwrap_err().reason.contains("CAN FD"));
        assert!(parse_line("(1.0) can0 123#0", 1).unwrap_err().reason.contains("odd"));
        // Found by `fuzz`: a multi-byte character in the data panicked the byte slicing.
        assert!(parse_line("(1.0) can0 123#01\u{fffd}0", 1).unwrap_err().reason.contains("not hex"));
        assert!(parse_line("(1.0) can0 123#+f", 1).unwrap_err().reason.contains("not hex"));
    }
}
