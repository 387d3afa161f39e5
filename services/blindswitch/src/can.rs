//! `can`: the CAN bus of the real hand from the command line, in the `candump -l` format of
//! can-utils: record a session on the rig, replay it onto a bus, decode it frame by frame.

use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use blindswitch_allegro_can::Message;
use blindswitch_can::candump::{self, LogLine};
use blindswitch_can::BusSpec;

/// The hand's CAN bus: dump, replay and decode `candump -l` logs.
///
/// Bus specs: `socketcan:can0` (a kernel interface: `ip link set can0 up type can bitrate
/// 1000000`) or `cannelloni:HOST:PORT[@LOCAL_HOST:LOCAL_PORT]` (a cannelloni tunnel; to listen
/// to a cannelloni daemon, give the local port it sends to).
///
/// Examples:
///   blindswitch can dump --bus socketcan:can0 --out session.log --seconds 10
///   blindswitch can decode session.log
///   blindswitch can replay session.log --bus socketcan:vcan0
///   candump -l can0   # the same format, from can-utils
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct CanArgs {
    #[command(subcommand)]
    command: CanCommand,
}

#[derive(Debug, clap::Subcommand)]
enum CanCommand {
    /// Write every frame on a bus to a candump log (stdout without --out).
    Dump {
        /// The bus.
        #[arg(long)]
        bus: String,
        /// The log file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
        /// Stop after this many frames.
        #[arg(long)]
        count: Option<u64>,
        /// Interface name written in the log.
        #[arg(long, default_value = "can0")]
        iface: String,
    },
    /// Send a candump log's frames onto a bus, with their original spacing.
    Replay {
        /// The log file.
        file: PathBuf,
        /// The bus.
        #[arg(long)]
        bus: String,
        /// Play faster (2 = twice as fast); 0 sends as fast as possible.
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
    },
    /// Print a candump log's frames as Allegro Hand v4 messages.
    Decode {
        /// The log file.
        file: PathBuf,
        /// The hand's device id.
        #[arg(long, default_value_t = 0)]
        device: u8,
    },
}

pub fn can(args: CanArgs) -> anyhow::Result<()> {
    match args.command {
        CanCommand::Dump { bus, out, seconds, count, iface } => dump(&bus, out, seconds, count, &iface),
        CanCommand::Replay { file, bus, speed } => replay(&file, &bus, speed),
        CanCommand::Decode { file, device } => {
            let lines = read_log(&file)?;
            let mut stdout = std::io::stdout().lock();
            let summary = decode(&lines, device, &mut stdout)?;
            writeln!(stdout, "{summary}")?;
            Ok(())
        }
    }
}

fn read_log(file: &PathBuf) -> anyhow::Result<Vec<LogLine>> {
    let text = std::fs::read_to_string(file).with_context(|| format!("cannot read {}", file.display()))?;
    candump::parse_log(&text).with_context(|| format!("{}", file.display()))
}

fn open(bus: &str) -> anyhow::Result<Box<dyn blindswitch_can::CanBus>> {
    let spec: BusSpec = bus.parse()?;
    Ok(blindswitch_can::open(&spec)?)
}

fn dump(
    bus: &str,
    out: Option<PathBuf>,
    seconds: Option<f64>,
    count: Option<u64>,
    iface: &str,
) -> anyhow::Result<()> {
    let mut can = open(bus)?;
    let mut writer: Box<dyn Write> = match &out {
        Some(path) => Box::new(BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => Box::new(std::io::stdout().lock()),
    };
    let start = blindswitch_bus::clock::wall_instant();
    let limit = seconds.map(Duration::from_secs_f64);
    let mut frames = 0u64;
    while count.is_none_or(|c| frames < c) && limit.is_none_or(|l| start.elapsed() < l) {
        if let Some(frame) = can.recv(Duration::from_millis(100))? {
            writeln!(writer, "{}", candump::format_line(blindswitch_bus::wall_ns(), iface, &frame))?;
            frames += 1;
        }
    }
    writer.flush()?;
    eprintln!("{frames} frames from {bus}");
    Ok(())
}

fn replay(file: &PathBuf, bus: &str, speed: f64) -> anyhow::Result<()> {
    let lines = read_log(file)?;
    let mut can = open(bus)?;
    let start = blindswitch_bus::clock::wall_instant();
    let first = lines.first().map_or(0, |l| l.stamp_ns);
    for line in &lines {
        if speed > 0.0 {
            let due = Duration::from_secs_f64((line.stamp_ns - first) as f64 * 1e-9 / speed);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        can.send(&line.frame)?;
    }
    eprintln!("{} frames onto {bus} in {:.2} s", lines.len(), start.elapsed().as_secs_f64());
    Ok(())
}

/// Writes one line per frame, decoded, and returns a summary; frames that do not decode are
/// shown with the reason and counted, not fatal.
fn decode(lines: &[LogLine], device: u8, out: &mut impl Write) -> anyhow::Result<String> {
    let first = lines.first().map_or(0, |l| l.stamp_ns);
    let (mut good, mut bad) = (0usize, 0usize);
    for line in lines {
        let t = (line.stamp_ns - first) as f64 * 1e-9;
        let frame = candump::format_frame(&line.frame);
        match Message::decode(&line.frame, device) {
            Ok(m) => {
                good += 1;
                writeln!(out, "{t:10.6} {frame:<22} {}", describe(&m))?;
            }
            Err(e) => {
                bad += 1;
                writeln!(out, "{t:10.6} {frame:<22} ! {e}")?;
            }
        }
    }
    Ok(format!("{} frames: {good} decoded, {bad} not Allegro v4 frames of device {device}", lines.len()))
}

fn describe(m: &Message) -> String {
    match m {
        Message::Position { finger, counts } => {
            let rad = counts.map(blindswitch_allegro::counts_to_rad);
            format!("position finger {finger}: {:.4} {:.4} {:.4} {:.4} rad", rad[0], rad[1], rad[2], rad[3])
        }
        Message::Torque { finger, pwm } => format!("torque finger {finger}: PWM {pwm:?}"),
        Message::Info(i) => format!(
            "hand info: hardware {:#06x}, firmware {:#06x}, {:?} hand, {} degC, status {:#04x}{}",
            i.hardware_version,
            i.firmware_version,
            i.handedness,
            i.temperature_c,
            i.status,
            if i.faults().is_empty() { String::new() } else { format!(" FAULTS: {}", i.faults().join(", ")) }
        ),
        other => format!("{other:?}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_decodes_frame_by_frame_and_bad_frames_are_shown_not_fatal() {
        let log = "(100.000000) can0 104#\n\
                   (100.000100) can0 200#R\n\
                   (100.000900) can0 200#00040004001E0000\n\
                   (100.003000) can0 080#E803000000000000\n\
                   (100.003100) can0 084#0102\n";
        let lines = candump::parse_log(log).unwrap();
        let mut out = Vec::new();
        let summary = decode(&lines, 0, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert!(text.contains("SystemOff"), "{text}");
        assert!(text.contains("Request { command: 128 }"), "{text}");
        assert!(text.contains("hand info: hardware 0x0400, firmware 0x0400, Right hand, 30 degC"), "{text}");
        assert!(text.contains("position finger 0: 0.0888 0.0000"), "{text}");
        assert!(text.contains("! frame 0x084 (position): 2 data bytes, expected 8"), "{text}");
        assert_eq!(summary, "5 frames: 4 decoded, 1 not Allegro v4 frames of device 0");
    }
}
