//! CAN transports behind one small frame-bus trait: SocketCAN (real adapters, `vcan`) and an
//! in-process bus (emulation and tests: this machine has no `vcan` module). The drivers above the
//! transport are the same for both.

mod in_process;
mod socket_can;

use std::time::Duration;

pub use in_process::{CanNetwork, InProcessBus};
pub use socket_can::SocketCanBus;

/// Largest standard (11-bit) identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A classic CAN 2.0A frame: 11-bit identifier, data or remote, up to 8 bytes.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u16,
    remote: bool,
    len: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A data frame; `None` for an identifier above 11 bits or more than 8 bytes.
    pub fn data(id: u16, payload: &[u8]) -> Option<Self> {
        if id > MAX_STANDARD_ID || payload.len() > 8 {
            return None;
        }
        let mut data = [0; 8];
        data[..payload.len()].copy_from_slice(payload);
        Some(Self {
            id,
            remote: false,
            len: payload.len() as u8,
            data,
        })
    }

    /// A data frame from an identifier masked to 11 bits and at most the first 8 bytes: for
    /// codecs whose messages are valid frames by construction.
    pub(crate) fn data_masked(id: u16, payload: &[u8]) -> Self {
        let len = payload.len().min(8);
        let mut data = [0; 8];
        data[..len].copy_from_slice(&payload[..len]);
        Self {
            id: id & MAX_STANDARD_ID,
            remote: false,
            len: len as u8,
            data,
        }
    }

    /// A remote frame from a masked identifier and a length capped at 8.
    pub(crate) fn remote_masked(id: u16, len: usize) -> Self {
        Self {
            id: id & MAX_STANDARD_ID,
            remote: true,
            len: len.min(8) as u8,
            data: [0; 8],
        }
    }

    /// A remote (RTR) frame asking for `len` bytes.
    pub fn remote(id: u16, len: u8) -> Option<Self> {
        if id > MAX_STANDARD_ID || len > 8 {
            return None;
        }
        Some(Self {
            id,
            remote: true,
            len,
            data: [0; 8],
        })
    }

    pub fn id(&self) -> u16 {
        self.id
    }

    pub fn is_remote(&self) -> bool {
        self.remote
    }

    /// The data length code.
    pub fn len(&self) -> usize {
        self.len as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The payload (empty for a remote frame).
    pub fn payload(&self) -> &[u8] {
        if self.remote {
            &[]
        } else {
            &self.data[..self.len as usize]
        }
    }
}

impl std::fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.remote {
            write!(f, "{:03X}#R{}", self.id, self.len)
        } else {
            write!(f, "{:03X}#", self.id)?;
            for b in self.payload() {
                write!(f, "{b:02X}")?;
            }
            Ok(())
        }
    }
}

/// Counters a bus keeps of what it hid from the caller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BusCounters {
    pub sent: u64,
    pub received: u64,
    /// Error frames read and skipped.
    pub error_frames: u64,
    /// Sends that found the transmit queue full (ENOBUFS) and were retried.
    pub buffer_full_retries: u64,
}

/// CAN transport errors, naming the interface.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error("CAN interface {interface:?} does not exist or cannot be opened: {source}")]
    Open {
        interface: String,
        #[source]
        source: std::io::Error,
    },
    #[error("CAN interface {interface}: {source}")]
    Io {
        interface: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "CAN interface {interface}: the transmit queue stayed full for {waited:?} ({retries} retries); \
         raise txqueuelen (ip link set {interface} txqueuelen 1000)"
    )]
    BufferFull {
        interface: String,
        retries: u64,
        waited: Duration,
    },
    #[error("CAN interface {interface}: the bus is closed")]
    Closed { interface: String },
}

/// A CAN bus endpoint.
pub trait CanBus: Send {
    /// The interface name for messages (`can0`, `in-process bus`).
    fn interface(&self) -> &str;
    /// Sends one frame; a full transmit queue is retried for a short budget, then an error.
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError>;
    /// The next frame, waiting at most `timeout` (zero: only what is already queued). Error
    /// frames are skipped and counted.
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError>;
    fn counters(&self) -> BusCounters;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_check_their_limits() {
        assert!(CanFrame::data(0x800, &[]).is_none());
        assert!(CanFrame::data(0x100, &[0; 9]).is_none());
        let f = CanFrame::data(0x180, &[1, 2, 3]).unwrap_or_else(|| panic!("valid"));
        assert_eq!(f.payload(), &[1, 2, 3]);
        assert_eq!(format!("{f:?}"), "180#010203");
        let r = CanFrame::remote(0x200, 7).unwrap_or_else(|| panic!("valid"));
        assert!(r.is_remote() && r.payload().is_empty() && r.len() == 7);
        assert_eq!(format!("{r:?}"), "200#R7");
    }
}
