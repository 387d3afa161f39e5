//! CAN frames and the transports that carry them.
//!
//! A [`CanBus`] sends and receives classic CAN 2.0 frames with 11-bit ids, which is all the
//! Allegro Hand speaks. Two transports: **SocketCAN** (`socketcan:can0`, the PEAK and USB
//! adapters the kernel knows) and **cannelloni over UDP** (`cannelloni:HOST:PORT`, the public
//! SocketCAN-over-Ethernet tunnel, format version 2), which reaches a hand on another machine
//! and lets the emulated hand be tested without a `vcan` kernel module. [`candump`] reads and
//! writes the `candump -l` log format of can-utils.
//!
//! Blocking, with timeouts: the hand's control loop runs on its own thread at 333 Hz and must
//! not share an executor with anything that could make it late. Knows nothing of Zenoh,
//! tokio or the Allegro protocol.
#![warn(missing_docs)]

pub mod candump;
pub mod cannelloni;
mod socketcan_bus;

use std::fmt;
use std::net::SocketAddr;
use std::str::FromStr;
use std::time::Duration;

pub use cannelloni::Cannelloni;
pub use socketcan_bus::SocketCanBus;

/// Largest 11-bit CAN id.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A classic CAN frame with an 11-bit id: data (0 to 8 bytes) or a remote request (RTR).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u16,
    remote: bool,
    len: u8,
    data: [u8; 8],
}

/// A frame that cannot exist on a classic CAN bus.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// The id does not fit in 11 bits.
    #[error("CAN id {id:#x} does not fit in 11 bits (at most {MAX_STANDARD_ID:#x})")]
    Id {
        /// The id given.
        id: u32,
    },
    /// More than 8 data bytes.
    #[error("CAN frame {id:#05x}: {len} data bytes, a classic frame holds at most 8")]
    Length {
        /// The frame's id.
        id: u16,
        /// The length given.
        len: usize,
    },
}

impl Frame {
    /// A data frame.
    pub fn data(id: u16, payload: &[u8]) -> Result<Self, FrameError> {
        check_id(id)?;
        if payload.len() > 8 {
            return Err(FrameError::Length { id, len: payload.len() });
        }
        let mut data = [0; 8];
        data[..payload.len()].copy_from_slice(payload);
        Ok(Self { id, remote: false, len: payload.len() as u8, data })
    }

    /// A remote request (RTR) with data length code `dlc`.
    pub fn remote(id: u16, dlc: u8) -> Result<Self, FrameError> {
        check_id(id)?;
        if dlc > 8 {
            return Err(FrameError::Length { id, len: usize::from(dlc) });
        }
        Ok(Self { id, remote: true, len: dlc, data: [0; 8] })
    }

    /// The 11-bit id.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// True for a remote request.
    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// The data length code (for a remote request, the length asked for).
    pub fn dlc(&self) -> u8 {
        self.len
    }

    /// The data bytes (empty for a remote request).
    pub fn payload(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..usize::from(self.len)]
        }
    }
}

fn check_id(id: u16) -> Result<(), FrameError> {
    if id > MAX_STANDARD_ID {
        return Err(FrameError::Id { id: u32::from(id) });
    }
    Ok(())
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&candump::format_frame(self))
    }
}

/// A CAN transport failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CanError {
    /// The transport's socket failed.
    #[error("CAN bus {bus}: {source}")]
    Io {
        /// The bus, as its spec (`socketcan:can0`, `cannelloni:host:port`).
        bus: String,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// A frame that cannot be sent (an id over 11 bits, more than 8 data bytes).
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// A bus spec that is not one of the forms.
    #[error("CAN bus spec {spec:?}: {reason}")]
    Spec {
        /// The spec as given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Where a CAN bus is: the text form is what a rig profile and `--bus` take.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BusSpec {
    /// `socketcan:IFACE`: a kernel CAN interface (bring it up first with
    /// `ip link set can0 up type can bitrate 1000000`).
    SocketCan {
        /// Interface name.
        iface: String,
    },
    /// `cannelloni:HOST:PORT[@LOCAL_HOST:LOCAL_PORT]`: a cannelloni peer at HOST:PORT; frames
    /// come back to the local address (by default an ephemeral port, on loopback when the peer
    /// is on loopback and on every interface otherwise; give the port the peer sends to, its
    /// `-r`, when it is a cannelloni daemon). Only datagrams from HOST:PORT are read.
    Cannelloni {
        /// The peer.
        remote: SocketAddr,
        /// Where to receive.
        local: Option<SocketAddr>,
    },
}

impl FromStr for BusSpec {
    type Err = CanError;

    fn from_str(spec: &str) -> Result<Self, CanError> {
        let bad = |reason: &str| CanError::Spec { spec: spec.to_owned(), reason: reason.to_owned() };
        let forms = "expected socketcan:IFACE or cannelloni:HOST:PORT[@LOCAL_HOST:LOCAL_PORT]";
        let (kind, rest) = spec.split_once(':').ok_or_else(|| bad(forms))?;
        match kind {
            "socketcan" => {
                if rest.is_empty() || rest.len() > 15 || rest.contains(['/', ' ', ':']) {
                    return Err(bad("not an interface name (e.g. can0)"));
                }
                Ok(Self::SocketCan { iface: rest.to_owned() })
            }
            "cannelloni" => {
                let (remote, local) = match rest.split_once('@') {
                    Some((r, l)) => (r, Some(l)),
                    None => (rest, None),
                };
                let addr = |text: &str, what: &str| {
                    resolve(text).ok_or_else(|| bad(&format!("{what} {text:?} is not HOST:PORT")))
                };
                Ok(Self::Cannelloni {
                    remote: addr(remote, "peer")?,
                    local: local.map(|l| addr(l, "local address")).transpose()?,
                })
            }
            _ => Err(bad(forms)),
        }
    }
}

fn resolve(text: &str) -> Option<SocketAddr> {
    use std::net::ToSocketAddrs;
    text.to_socket_addrs().ok()?.next()
}

impl fmt::Display for BusSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SocketCan { iface } => write!(f, "socketcan:{iface}"),
            Self::Cannelloni { remote, local: None } => write!(f, "cannelloni:{remote}"),
            Self::Cannelloni { remote, local: Some(l) } => write!(f, "cannelloni:{remote}@{l}"),
        }
    }
}

/// A CAN bus: frames out, frames in.
pub trait CanBus: Send {
    /// Sends one frame.
    fn send(&mut self, frame: &Frame) -> Result<(), CanError>;

    /// Sends frames that belong together (a transport may put them in one packet).
    fn send_all(&mut self, frames: &[Frame]) -> Result<(), CanError> {
        frames.iter().try_for_each(|f| self.send(f))
    }

    /// The next frame, waiting at most `timeout`; `None` when none came. A zero timeout only
    /// takes what has arrived already. The kernel rounds a socket timeout up to its tick (4 ms
    /// at 250 Hz): a loop that must wake more often sleeps and polls with a zero timeout.
    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, CanError>;

    /// Packets or frames that arrived malformed and were dropped.
    fn malformed(&self) -> u64 {
        0
    }

    /// Packets from a sender that is not this bus's peer, dropped unread (a tunnel over a
    /// network; a kernel CAN interface has none).
    fn foreign(&self) -> u64 {
        0
    }
}

/// Opens the bus a spec names.
pub fn open(spec: &BusSpec) -> Result<Box<dyn CanBus>, CanError> {
    match spec {
        BusSpec::SocketCan { iface } => Ok(Box::new(SocketCanBus::open(iface)?)),
        BusSpec::Cannelloni { remote, local } => Ok(Box::new(Cannelloni::connect(*remote, *local)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_refuse_long_ids_and_payloads() {
        assert!(matches!(Frame::data(0x800, &[]), Err(FrameError::Id { id: 0x800 })));
        let e = Frame::data(0x84, &[0; 9]).unwrap_err();
        assert_eq!(e.to_string(), "CAN frame 0x084: 9 data bytes, a classic frame holds at most 8");
        let rtr = Frame::remote(0x200, 0).unwrap();
        assert!(rtr.is_remote() && rtr.payload().is_empty());
        assert_eq!(Frame::data(0x180, &[1, 2, 3]).unwrap().payload(), &[1, 2, 3]);
    }

    #[test]
    fn bus_specs_parse_and_print() {
        assert_eq!("socketcan:can0".parse::<BusSpec>().unwrap(), BusSpec::SocketCan { iface: "can0".into() });
        let spec: BusSpec = "cannelloni:127.0.0.1:20000@127.0.0.1:20001".parse().unwrap();
        assert_eq!(spec.to_string(), "cannelloni:127.0.0.1:20000@127.0.0.1:20001");
        let e = "cannelloni:nowhere".parse::<BusSpec>().unwrap_err().to_string();
        assert!(e.contains("\"nowhere\" is not HOST:PORT"), "{e}");
        let e = "pcan:usb1".parse::<BusSpec>().unwrap_err().to_string();
        assert!(e.contains("expected socketcan:IFACE or cannelloni:"), "{e}");
    }

    #[test]
    fn a_missing_socketcan_interface_is_named_in_the_error() {
        let e = open(&BusSpec::SocketCan { iface: "nocan7".into() }).err().unwrap().to_string();
        assert!(e.starts_with("CAN bus socketcan:nocan7: "), "{e}");
    }
}
