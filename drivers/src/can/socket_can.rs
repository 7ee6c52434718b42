//! SocketCAN through the `socketcan` crate: non-blocking, all pending frames drained per cycle,
//! error frames skipped and counted, ENOBUFS retried within a budget and counted.

use std::time::{Duration, Instant};

use socketcan::{CanSocket, EmbeddedFrame, Socket, StandardId};

use super::{BusCounters, CanBus, CanError, CanFrame};

/// How long a send retries a full transmit queue (ENOBUFS) before giving up.
const SEND_BUDGET: Duration = Duration::from_micros(500);

/// A SocketCAN interface (`can0`, `vcan0`, …).
pub struct SocketCanBus {
    interface: String,
    socket: CanSocket,
    counters: BusCounters,
}

impl std::fmt::Debug for SocketCanBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SocketCanBus")
            .field("interface", &self.interface)
            .finish_non_exhaustive()
    }
}

impl SocketCanBus {
    /// Opens an interface; the error names it when it does not exist (or this kernel has no CAN
    /// support).
    pub fn open(interface: &str) -> Result<Self, CanError> {
        let open = |source| CanError::Open {
            interface: interface.to_owned(),
            source,
        };
        let socket = CanSocket::open(interface).map_err(open)?;
        socket.set_nonblocking(true).map_err(open)?;
        Ok(Self {
            interface: interface.to_owned(),
            socket,
            counters: BusCounters::default(),
        })
    }

    fn io(&self, source: std::io::Error) -> CanError {
        CanError::Io {
            interface: self.interface.clone(),
            source,
        }
    }
}

fn to_socketcan(frame: &CanFrame) -> Option<socketcan::CanFrame> {
    let id = StandardId::new(frame.id())?;
    if frame.is_remote() {
        socketcan::CanFrame::new_remote(id, frame.len())
    } else {
        socketcan::CanFrame::new(id, frame.payload())
    }
}

fn from_socketcan(frame: &socketcan::CanFrame) -> Option<CanFrame> {
    let id = match frame.id() {
        socketcan::Id::Standard(id) => id.as_raw(),
        // The Allegro and every device here use 11-bit identifiers.
        socketcan::Id::Extended(_) => return None,
    };
    if frame.is_remote_frame() {
        CanFrame::remote(id, frame.dlc() as u8)
    } else {
        CanFrame::data(id, frame.data())
    }
}

impl CanBus for SocketCanBus {
    fn interface(&self) -> &str {
        &self.interface
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let Some(raw) = to_socketcan(frame) else {
            return Err(self.io(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("frame {frame:?} is not a valid standard frame"),
            )));
        };
        let started = Instant::now();
        loop {
            match self.socket.write_frame(&raw) {
                Ok(()) => {
                    self.counters.sent += 1;
                    return Ok(());
                }
                Err(e)
                    if e.raw_os_error() == Some(nix::libc::ENOBUFS)
                        || e.kind() == std::io::ErrorKind::WouldBlock =>
                {
                    self.counters.buffer_full_retries += 1;
                    if started.elapsed() > SEND_BUDGET {
                        return Err(CanError::BufferFull {
                            interface: self.interface.clone(),
                            retries: self.counters.buffer_full_retries,
                            waited: started.elapsed(),
                        });
                    }
                    std::thread::yield_now();
                }
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let read = if left.is_zero() {
                self.socket.read_frame()
            } else {
                self.socket.read_frame_timeout(left)
            };
            match read {
                Ok(socketcan::CanFrame::Error(_)) => {
                    self.counters.error_frames += 1;
                }
                Ok(frame) => match from_socketcan(&frame) {
                    Some(frame) => {
                        self.counters.received += 1;
                        return Ok(Some(frame));
                    }
                    None => self.counters.error_frames += 1,
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    fn counters(&self) -> BusCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// This machine's kernel has no CAN support: opening must fail and name the interface.
    #[test]
    fn a_missing_interface_is_named() {
        match SocketCanBus::open("rigcan7") {
            Ok(_) => {} // a machine with such an interface: nothing to check
            Err(e) => {
                let text = e.to_string();
                assert!(text.contains("\"rigcan7\""), "{text}");
            }
        }
    }
}

/// Hardware tests: run with `cargo test -p drivers --features can-hardware` on a machine with a
/// `vcan0` (`ip link add vcan0 type vcan && ip link set vcan0 up`) or a real adapter; set
/// `RIG_CAN_INTERFACE` to use another interface.
#[cfg(all(test, feature = "can-hardware"))]
mod hardware {
    use super::*;

    fn interface() -> String {
        std::env::var("RIG_CAN_INTERFACE").unwrap_or_else(|_| "vcan0".into())
    }

    #[test]
    fn frames_go_round_a_real_interface() -> Result<(), CanError> {
        let mut a = SocketCanBus::open(&interface())?;
        let mut b = SocketCanBus::open(&interface())?;
        let sent =
            CanFrame::data(0x184, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap_or_else(|| panic!("valid"));
        a.send(&sent)?;
        let got = b.recv(Duration::from_millis(100))?;
        assert_eq!(got, Some(sent));
        let rtr = CanFrame::remote(0x200, 7).unwrap_or_else(|| panic!("valid"));
        a.send(&rtr)?;
        assert_eq!(b.recv(Duration::from_millis(100))?, Some(rtr));
        // A burst of 4 torque-sized frames per cycle for 100 cycles: ENOBUFS is retried.
        for _ in 0..400 {
            a.send(&sent)?;
        }
        let mut n = 0;
        while b.recv(Duration::from_millis(20))?.is_some() {
            n += 1;
        }
        assert_eq!(n, 400);
        Ok(())
    }
}
