//! cannelloni, SocketCAN over Ethernet: UDP packets in its format version 2, big-endian.
//!
//! A packet is a header (version 2, op code 0 = data, a sequence number, a u16 frame count)
//! and that many frames: the Linux `can_id` as u32 (with its EFF/RTR/ERR flag bits), a length
//! byte (its top bit marks a CAN FD frame, which then has a flags byte), and the data; a remote
//! request carries no data bytes. The public tunnel's daemon (`cannelloni -I can0 -R host -r
//! port -l port`) speaks it, so does [`Cannelloni`], on either end.

use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use crate::{CanBus, CanError, Frame};

/// The format version this module speaks.
pub const VERSION: u8 = 2;
/// Op code of a data packet.
pub const OP_DATA: u8 = 0;
/// Extended (29-bit) id flag of the Linux `can_id`.
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// Remote-request flag of the Linux `can_id`.
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// Error-frame flag of the Linux `can_id`.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// CAN FD marker in the length byte.
pub const CANFD_FRAME: u8 = 0x80;
const HEADER_BYTES: usize = 5;
/// Largest UDP payload we send or expect (a standard Ethernet MTU).
const MAX_PACKET: usize = 1472;

/// A packet that is not cannelloni version 2 data.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannelloni packet of {len} bytes: {reason}")]
pub struct PacketError {
    /// The packet's length.
    pub len: usize,
    /// What is wrong with it.
    pub reason: String,
}

/// What a packet held.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Packet {
    /// Its sequence number.
    pub seq: u8,
    /// The classic frames with 11-bit ids.
    pub frames: Vec<Frame>,
    /// Frames it held that this crate does not carry (29-bit ids, error frames, CAN FD).
    pub skipped: usize,
}

/// Writes frames as one packet.
pub fn encode(seq: u8, frames: &[Frame]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_BYTES + frames.len() * 13);
    out.extend_from_slice(&[VERSION, OP_DATA, seq]);
    out.extend_from_slice(&(frames.len() as u16).to_be_bytes());
    for f in frames {
        let flags = if f.is_remote() { CAN_RTR_FLAG } else { 0 };
        out.extend_from_slice(&(u32::from(f.id()) | flags).to_be_bytes());
        out.push(f.dlc());
        out.extend_from_slice(f.payload());
    }
    out
}

/// Reads a packet.
pub fn decode(packet: &[u8]) -> Result<Packet, PacketError> {
    let bad = |reason: String| PacketError { len: packet.len(), reason };
    if packet.len() < HEADER_BYTES {
        return Err(bad(format!("shorter than the {HEADER_BYTES}-byte header")));
    }
    if packet[0] != VERSION {
        return Err(bad(format!("version {}, expected {VERSION}", packet[0])));
    }
    if packet[1] != OP_DATA {
        return Err(bad(format!("op code {}, expected {OP_DATA} (data)", packet[1])));
    }
    let count = usize::from(u16::from_be_bytes([packet[3], packet[4]]));
    let mut out = Packet { seq: packet[2], frames: Vec::with_capacity(count), skipped: 0 };
    let mut at = HEADER_BYTES;
    for i in 0..count {
        let truncated = |what: &str| bad(format!("frame {i} of {count} is cut off in its {what}"));
        let head = packet.get(at..at + 5).ok_or_else(|| truncated("header"))?;
        let can_id = u32::from_be_bytes([head[0], head[1], head[2], head[3]]);
        let mut len = head[4];
        at += 5;
        let fd = len & CANFD_FRAME != 0;
        if fd {
            len &= !CANFD_FRAME;
            at += 1; // the CAN FD flags byte
        }
        let remote = can_id & CAN_RTR_FLAG != 0;
        let data_len = if remote { 0 } else { usize::from(len) };
        let data = packet.get(at..at + data_len).ok_or_else(|| truncated("data"))?;
        at += data_len;
        if fd || can_id & (CAN_EFF_FLAG | CAN_ERR_FLAG) != 0 || len > 8 {
            out.skipped += 1;
            continue;
        }
        let id = (can_id & 0x7FF) as u16;
        let frame = if remote { Frame::remote(id, len) } else { Frame::data(id, data) };
        out.frames.push(frame.map_err(|e| bad(e.to_string()))?);
    }
    Ok(out)
}

/// One end of a cannelloni tunnel over UDP.
#[derive(Debug)]
pub struct Cannelloni {
    socket: UdpSocket,
    name: String,
    peer: Option<SocketAddr>,
    /// A listening end answers whoever sent to it last; a connected end reads only its peer.
    follow_sender: bool,
    seq: u8,
    inbox: VecDeque<Frame>,
    malformed: u64,
    foreign: u64,
    unsent: u64,
    buf: Vec<u8>,
}

impl Cannelloni {
    /// The end that talks to a peer at `remote`, receiving on `local` (when `None`, an
    /// ephemeral port: on loopback for a peer on loopback, else on every interface). It reads
    /// datagrams from `remote` only: anyone else's are counted ([`CanBus::foreign`]) and
    /// dropped unread, so a host on the network cannot put positions into the hand's loop.
    pub fn connect(remote: SocketAddr, local: Option<SocketAddr>) -> Result<Self, CanError> {
        let name = match local {
            Some(l) => format!("cannelloni:{remote}@{l}"),
            None => format!("cannelloni:{remote}"),
        };
        let ip: std::net::IpAddr = match (remote.is_ipv4(), remote.ip().is_loopback()) {
            (true, true) => std::net::Ipv4Addr::LOCALHOST.into(),
            (true, false) => std::net::Ipv4Addr::UNSPECIFIED.into(),
            (false, true) => std::net::Ipv6Addr::LOCALHOST.into(),
            (false, false) => std::net::Ipv6Addr::UNSPECIFIED.into(),
        };
        let socket = UdpSocket::bind(local.unwrap_or(SocketAddr::new(ip, 0)))
            .map_err(|source| CanError::Io { bus: name.clone(), source })?;
        Ok(Self::with_socket(socket, name, Some(remote), false))
    }

    /// The end that waits on `local` and answers whoever sent to it last (the emulated hand).
    pub fn listen(local: SocketAddr) -> Result<Self, CanError> {
        let name = format!("cannelloni listening on {local}");
        let socket = UdpSocket::bind(local).map_err(|source| CanError::Io { bus: name.clone(), source })?;
        Ok(Self::with_socket(socket, name, None, true))
    }

    fn with_socket(socket: UdpSocket, name: String, peer: Option<SocketAddr>, follow_sender: bool) -> Self {
        Self {
            socket,
            name,
            peer,
            follow_sender,
            seq: 0,
            inbox: VecDeque::new(),
            malformed: 0,
            foreign: 0,
            unsent: 0,
            buf: vec![0; 65_536],
        }
    }

    /// The address this end receives on.
    pub fn local_addr(&self) -> Result<SocketAddr, CanError> {
        self.socket.local_addr().map_err(|source| self.io(source))
    }

    /// Frames dropped because no peer had sent anything yet (a listening end).
    pub fn unsent(&self) -> u64 {
        self.unsent
    }

    fn io(&self, source: std::io::Error) -> CanError {
        CanError::Io { bus: self.name.clone(), source }
    }

    /// Reads one datagram if one comes within `timeout` (zero: only one already here).
    fn receive(&mut self, timeout: Duration) -> Result<bool, CanError> {
        let result = if timeout.is_zero() {
            self.socket.set_nonblocking(true).map_err(|e| self.io(e))?;
            let r = self.socket.recv_from(&mut self.buf);
            self.socket.set_nonblocking(false).map_err(|e| self.io(e))?;
            r
        } else {
            self.socket.set_read_timeout(Some(timeout)).map_err(|e| self.io(e))?;
            self.socket.recv_from(&mut self.buf)
        };
        let (n, from) = match result {
            Ok(got) => got,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
                return Ok(false)
            }
            // A port nobody listens on answers with ICMP, which Linux reports on the next read.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => return Ok(false),
            Err(e) => return Err(self.io(e)),
        };
        if !self.follow_sender && self.peer != Some(from) {
            // Counted and dropped unread; logged at the first and then every 1,000th, so a
            // flood cannot fill the log.
            self.foreign += 1;
            if self.foreign % 1000 == 1 {
                tracing::warn!(bus = %self.name, %from, dropped = self.foreign, "dropped a packet from a sender that is not the peer");
            }
            return Ok(true);
        }
        match decode(&self.buf[..n]) {
            Ok(packet) => {
                if self.follow_sender {
                    self.peer = Some(from);
                }
                self.inbox.extend(packet.frames);
            }
            Err(e) => {
                self.malformed += 1;
                tracing::warn!(bus = %self.name, %from, "dropped a packet: {e}");
            }
        }
        Ok(true)
    }
}

impl CanBus for Cannelloni {
    fn send(&mut self, frame: &Frame) -> Result<(), CanError> {
        self.send_all(std::slice::from_ref(frame))
    }

    fn send_all(&mut self, frames: &[Frame]) -> Result<(), CanError> {
        let Some(peer) = self.peer else {
            self.unsent += frames.len() as u64;
            return Ok(());
        };
        // 13 bytes per classic frame at most: a packet of 100 frames stays under the MTU.
        for chunk in frames.chunks((MAX_PACKET - HEADER_BYTES) / 13) {
            let packet = encode(self.seq, chunk);
            self.seq = self.seq.wrapping_add(1);
            match self.socket.send_to(&packet, peer) {
                Ok(_) => {}
                // The peer is not up (yet): like a frame on a bus with no one to acknowledge it.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                Err(e) => return Err(self.io(e)),
            }
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, CanError> {
        #[expect(clippy::disallowed_methods, reason = "a socket timeout is wall time by nature")]
        let start = std::time::Instant::now();
        loop {
            if let Some(f) = self.inbox.pop_front() {
                return Ok(Some(f));
            }
            let left = timeout.saturating_sub(start.elapsed());
            // A datagram that was malformed leaves the inbox empty: wait on for the rest.
            if !self.receive(left)? && start.elapsed() >= timeout {
                return Ok(None);
            }
        }
    }

    fn malformed(&self) -> u64 {
        self.malformed
    }

    fn foreign(&self) -> u64 {
        self.foreign
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_packet_written_by_hand_from_the_format_decodes() {
        // version 2, data, seq 7, two frames: 0x204 with 8 bytes, and an RTR 0x200 (dlc 0).
        let packet = [
            2, 0, 7, 0, 2, //
            0, 0, 0x02, 0x04, 8, 1, 2, 3, 4, 5, 6, 7, 8, //
            0x40, 0, 0x02, 0x00, 0,
        ];
        let p = decode(&packet).unwrap();
        assert_eq!(p.seq, 7);
        assert_eq!(
            p.frames,
            vec![Frame::data(0x204, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap(), Frame::remote(0x200, 0).unwrap()]
        );
        assert_eq!(encode(7, &p.frames), packet);
    }

    #[test]
    fn extended_and_fd_frames_are_skipped_not_misread() {
        let packet = [
            2, 0, 0, 0, 3, //
            0x80, 0x01, 0x02, 0x03, 1, 0xAA, // 29-bit id, 1 byte
            0, 0, 0x01, 0x00, 0x82, 0x01, 0xBB, 0xCC, // CAN FD, flags, 2 bytes
            0, 0, 0x01, 0x23, 1, 0xDD,
        ];
        let p = decode(&packet).unwrap();
        assert_eq!(p.skipped, 2);
        assert_eq!(p.frames, vec![Frame::data(0x123, &[0xDD]).unwrap()]);
    }

    #[test]
    fn malformed_packets_are_refused_with_the_reason() {
        assert!(decode(&[2, 0, 0]).unwrap_err().reason.contains("header"));
        assert!(decode(&[1, 0, 0, 0, 0]).unwrap_err().reason.contains("version 1"));
        assert!(decode(&[2, 1, 0, 0, 0]).unwrap_err().reason.contains("op code 1"));
        let e = decode(&[2, 0, 0, 0, 1, 0, 0, 1, 0, 8, 1, 2]).unwrap_err();
        assert_eq!(e.to_string(), "cannelloni packet of 12 bytes: frame 0 of 1 is cut off in its data");
    }

    #[test]
    fn two_ends_exchange_frames_over_udp_and_garbage_is_counted() {
        let mut hand = Cannelloni::listen("127.0.0.1:0".parse().unwrap()).unwrap();
        let at = hand.local_addr().unwrap();
        let mut pc = Cannelloni::connect(at, None).unwrap();
        // Before the PC spoke, the listening end has nobody to send to.
        hand.send(&Frame::data(0x84, &[0; 8]).unwrap()).unwrap();
        assert_eq!(hand.unsent(), 1);
        let burst: Vec<Frame> = (0..4).map(|f| Frame::data(0x180 + f, &[f as u8; 8]).unwrap()).collect();
        pc.send_all(&burst).unwrap();
        let got: Vec<Frame> = (0..4).map(|_| hand.recv(Duration::from_secs(2)).unwrap().unwrap()).collect();
        assert_eq!(got, burst);
        hand.send(&Frame::remote(0x200, 0).unwrap()).unwrap();
        assert_eq!(pc.recv(Duration::from_secs(2)).unwrap(), Some(Frame::remote(0x200, 0).unwrap()));
        // Garbage: counted, dropped, and the next good packet still comes through.
        let raw = UdpSocket::bind("127.0.0.1:0").unwrap();
        raw.send_to(&[9, 9, 9], at).unwrap();
        raw.send_to(&encode(0, &burst[..1]), at).unwrap();
        assert_eq!(hand.recv(Duration::from_secs(2)).unwrap(), Some(burst[0]));
        assert_eq!(hand.malformed(), 1);
        assert_eq!(hand.recv(Duration::ZERO).unwrap(), None);
        assert_eq!(hand.recv(Duration::from_millis(20)).unwrap(), None);
    }

    #[test]
    fn a_connected_end_reads_its_peer_only_and_counts_the_rest() {
        let mut hand = Cannelloni::listen("127.0.0.1:0".parse().unwrap()).unwrap();
        let mut pc = Cannelloni::connect(hand.local_addr().unwrap(), None).unwrap();
        let pc_at = pc.local_addr().unwrap();
        assert!(pc_at.ip().is_loopback(), "a peer on loopback is answered on loopback only: {pc_at}");
        pc.send(&Frame::remote(0x200, 0).unwrap()).unwrap();
        assert!(hand.recv(Duration::from_secs(2)).unwrap().is_some());
        // A well-formed packet of positions from someone else: never read.
        let spoof = UdpSocket::bind("127.0.0.1:0").unwrap();
        let fake = Frame::data(0x204, &[0xFF; 8]).unwrap();
        for _ in 0..5 {
            spoof.send_to(&encode(0, &[fake]), pc_at).unwrap();
        }
        let real = Frame::data(0x205, &[1; 8]).unwrap();
        hand.send(&real).unwrap();
        assert_eq!(pc.recv(Duration::from_secs(2)).unwrap(), Some(real));
        assert_eq!(pc.recv(Duration::from_millis(50)).unwrap(), None);
        assert_eq!(pc.foreign(), 5);
        assert_eq!(pc.malformed(), 0);
    }
}
