//! An in-process CAN bus: every node receives what the other nodes send, in order, through
//! bounded queues (a full queue behaves like a full SocketCAN transmit queue).

use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::{BusCounters, CanBus, CanError, CanFrame};

/// Frames a node may have waiting before senders see "buffer full".
const QUEUE_DEPTH: usize = 1024;
/// How long a send retries a full queue.
const SEND_BUDGET: Duration = Duration::from_millis(1);

#[derive(Debug, Default)]
struct Wires {
    nodes: Vec<(usize, SyncSender<CanFrame>)>,
    next_id: usize,
}

/// The bus itself; [`CanNetwork::node`] attaches a new endpoint.
#[derive(Debug, Clone, Default)]
pub struct CanNetwork {
    name: String,
    wires: Arc<Mutex<Wires>>,
}

impl CanNetwork {
    pub fn new(name: &str) -> Self {
        Self {
            name: name.to_owned(),
            wires: Arc::default(),
        }
    }

    /// A new endpoint on the bus.
    pub fn node(&self) -> InProcessBus {
        let (tx, rx) = sync_channel(QUEUE_DEPTH);
        let mut wires = self.wires.lock().unwrap_or_else(|p| p.into_inner());
        let id = wires.next_id;
        wires.next_id += 1;
        wires.nodes.push((id, tx));
        InProcessBus {
            name: self.name.clone(),
            id,
            wires: self.wires.clone(),
            rx,
            counters: BusCounters::default(),
        }
    }
}

/// One endpoint of a [`CanNetwork`].
#[derive(Debug)]
pub struct InProcessBus {
    name: String,
    id: usize,
    wires: Arc<Mutex<Wires>>,
    rx: Receiver<CanFrame>,
    counters: BusCounters,
}

impl CanBus for InProcessBus {
    fn interface(&self) -> &str {
        &self.name
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let started = Instant::now();
        let wires = self.wires.lock().unwrap_or_else(|p| p.into_inner());
        for (id, tx) in &wires.nodes {
            if *id == self.id {
                continue;
            }
            loop {
                match tx.try_send(*frame) {
                    Ok(()) => break,
                    // A node that went away no longer listens.
                    Err(TrySendError::Disconnected(_)) => break,
                    Err(TrySendError::Full(_)) => {
                        self.counters.buffer_full_retries += 1;
                        if started.elapsed() > SEND_BUDGET {
                            return Err(CanError::BufferFull {
                                interface: self.name.clone(),
                                retries: self.counters.buffer_full_retries,
                                waited: started.elapsed(),
                            });
                        }
                        std::thread::yield_now();
                    }
                }
            }
        }
        self.counters.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        let frame = if timeout.is_zero() {
            self.rx.try_recv().ok()
        } else {
            match self.rx.recv_timeout(timeout) {
                Ok(frame) => Some(frame),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(CanError::Closed {
                        interface: self.name.clone(),
                    });
                }
            }
        };
        if frame.is_some() {
            self.counters.received += 1;
        }
        Ok(frame)
    }

    fn counters(&self) -> BusCounters {
        self.counters
    }
}

impl Drop for InProcessBus {
    fn drop(&mut self) {
        let mut wires = self.wires.lock().unwrap_or_else(|p| p.into_inner());
        wires.nodes.retain(|(id, _)| *id != self.id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16) -> CanFrame {
        CanFrame::data(id, &[1, 2]).unwrap_or_else(|| panic!("valid frame"))
    }

    #[test]
    fn every_other_node_receives_in_order() -> Result<(), CanError> {
        let net = CanNetwork::new("test bus");
        let mut a = net.node();
        let mut b = net.node();
        let mut c = net.node();
        a.send(&frame(1))?;
        a.send(&frame(2))?;
        for node in [&mut b, &mut c] {
            assert_eq!(node.recv(Duration::ZERO)?.map(|f| f.id()), Some(1));
            assert_eq!(node.recv(Duration::ZERO)?.map(|f| f.id()), Some(2));
            assert_eq!(node.recv(Duration::ZERO)?, None);
        }
        assert_eq!(
            a.recv(Duration::from_millis(1))?,
            None,
            "no echo to the sender"
        );
        Ok(())
    }

    #[test]
    fn a_full_queue_is_retried_then_reported() {
        let net = CanNetwork::new("small bus");
        let mut a = net.node();
        let _b = net.node();
        let mut result = Ok(());
        for i in 0..(QUEUE_DEPTH + 1) {
            result = a.send(&frame((i % 0x7FF) as u16));
        }
        assert!(matches!(result, Err(CanError::BufferFull { .. })));
        assert!(a.counters().buffer_full_retries > 0);
    }
}
