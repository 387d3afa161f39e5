//! SocketCAN: a kernel CAN interface (a PEAK or other USB adapter, or `vcan` for tests).

use std::time::Duration;

use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Socket, StandardId};

use crate::{CanBus, CanError, Frame};

/// A raw SocketCAN socket on one interface.
#[derive(Debug)]
pub struct SocketCanBus {
    socket: CanSocket,
    name: String,
    skipped: u64,
}

impl SocketCanBus {
    /// Opens `iface` (it must be up: `ip link set can0 up type can bitrate 1000000`).
    pub fn open(iface: &str) -> Result<Self, CanError> {
        let name = format!("socketcan:{iface}");
        let socket = CanSocket::open(iface).map_err(|source| CanError::Io { bus: name.clone(), source })?;
        Ok(Self { socket, name, skipped: 0 })
    }

    fn io(&self, source: std::io::Error) -> CanError {
        CanError::Io { bus: self.name.clone(), source }
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, frame: &Frame) -> Result<(), CanError> {
        let id =
            StandardId::new(frame.id()).ok_or_else(|| self.io(std::io::ErrorKind::InvalidInput.into()))?;
        let out = if frame.is_remote() {
            CanFrame::new_remote(id, usize::from(frame.dlc()))
        } else {
            CanFrame::new(id, frame.payload())
        };
        let out = out.ok_or_else(|| self.io(std::io::ErrorKind::InvalidInput.into()))?;
        self.socket.write_frame_insist(&out).map_err(|e| self.io(e))
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, CanError> {
        loop {
            let got = if timeout.is_zero() {
                self.socket.set_nonblocking(true).map_err(|e| self.io(e))?;
                let r = self.socket.read_frame();
                self.socket.set_nonblocking(false).map_err(|e| self.io(e))?;
                r
            } else {
                self.socket.read_frame_timeout(timeout)
            };
            let frame = match got {
                Ok(f) => f,
                Err(e)
                    if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
                {
                    return Ok(None)
                }
                Err(e) => return Err(self.io(e)),
            };
            let socketcan::Id::Standard(id) = frame.id() else {
                self.skipped += 1;
                continue;
            };
            let ours = match frame {
                CanFrame::Data(_) => Frame::data(id.as_raw(), frame.data()),
                CanFrame::Remote(_) => Frame::remote(id.as_raw(), frame.dlc() as u8),
                CanFrame::Error(_) => {
                    self.skipped += 1;
                    continue;
                }
            };
            match ours {
                Ok(f) => return Ok(Some(f)),
                Err(_) => self.skipped += 1,
            }
        }
    }

    fn malformed(&self) -> u64 {
        self.skipped
    }
}
