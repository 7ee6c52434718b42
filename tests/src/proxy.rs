//! A misbehaving xArm controller: a TCP proxy between the driver and the emulator that passes
//! the command port and the real-time report port through, logs every request the driver sends
//! (with the time it arrived), and on demand breaks either stream the way a failing controller,
//! cable or switch would: the report stream closed, stalled (connection open, nothing sent),
//! garbled (a packet whose length field is garbage) or carrying NaN joints; the command port
//! closed or stalled (requests swallowed, no replies).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use drivers::xarm::codec::{Register, RequestFrame};
use drivers::xarm::driver::DriverConfig;
use drivers::xarm::emulator::EmulatorAddresses;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::task::JoinSet;

/// What the proxy does to the real-time reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReportFault {
    /// Forwarded as they come.
    Pass,
    /// The connection to the driver is closed.
    Close,
    /// Nothing is forwarded; the connection stays open.
    Stall,
    /// Every packet goes out with a garbage length field.
    Garble,
    /// Every packet goes out with joint 2 = NaN.
    NanJoints,
}

/// What the proxy does to the command port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandFault {
    Pass,
    /// Both connections are closed.
    Close,
    /// Requests are swallowed (logged, not delivered) and no reply comes back.
    Stall,
}

/// One request the driver sent through the proxy.
#[derive(Debug, Clone)]
pub struct Logged {
    pub at: Instant,
    pub register: Register,
    pub params: Vec<u8>,
    /// Passed on to the controller (false while the command port is stalled).
    pub delivered: bool,
}

#[derive(Debug)]
struct Shared {
    report: Mutex<ReportFault>,
    command: Mutex<CommandFault>,
    last_good_report: Mutex<Option<Instant>>,
    log: Mutex<Vec<Logged>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The proxy. Dropping it closes every connection.
#[derive(Debug)]
pub struct ArmProxy {
    command: SocketAddr,
    real_time: SocketAddr,
    shared: Arc<Shared>,
    tasks: JoinSet<()>,
}

/// How often a quiet connection looks at its fault (a close or a stall takes effect within it).
const POLL: Duration = Duration::from_millis(2);

impl ArmProxy {
    /// Listens on free loopback ports in front of `upstream`. Must be called inside a runtime.
    pub async fn start(upstream: EmulatorAddresses) -> std::io::Result<Self> {
        let command = TcpListener::bind("127.0.0.1:0").await?;
        let real_time = TcpListener::bind("127.0.0.1:0").await?;
        let shared = Arc::new(Shared {
            report: Mutex::new(ReportFault::Pass),
            command: Mutex::new(CommandFault::Pass),
            last_good_report: Mutex::new(None),
            log: Mutex::new(Vec::new()),
        });
        let addresses = (command.local_addr()?, real_time.local_addr()?);
        let mut tasks = JoinSet::new();
        tasks.spawn(accept(command, upstream.command, shared.clone(), true));
        tasks.spawn(accept(real_time, upstream.real_time, shared.clone(), false));
        Ok(Self {
            command: addresses.0,
            real_time: addresses.1,
            shared,
            tasks,
        })
    }

    /// The command port the driver should connect to.
    pub fn command_address(&self) -> SocketAddr {
        self.command
    }

    /// The real-time report port the driver should connect to.
    pub fn real_time_address(&self) -> SocketAddr {
        self.real_time
    }

    /// Driver settings that go through the proxy.
    pub fn driver_config(&self) -> DriverConfig {
        DriverConfig {
            host: self.command.ip(),
            command_port: self.command.port(),
            real_time_port: self.real_time.port(),
            ..DriverConfig::default()
        }
    }

    /// Breaks (or heals) the report stream from now on; returns when that was.
    pub fn set_report_fault(&self, fault: ReportFault) -> Instant {
        *lock(&self.shared.report) = fault;
        Instant::now()
    }

    /// Breaks (or heals) the command port from now on; returns when that was.
    pub fn set_command_fault(&self, fault: CommandFault) -> Instant {
        *lock(&self.shared.command) = fault;
        Instant::now()
    }

    /// When the last intact report went out to the driver.
    pub fn last_good_report(&self) -> Option<Instant> {
        *lock(&self.shared.last_good_report)
    }

    /// Every request seen so far.
    pub fn requests(&self) -> Vec<Logged> {
        lock(&self.shared.log).clone()
    }

    /// Requests to `register` seen so far.
    pub fn requests_to(&self, register: Register) -> Vec<Logged> {
        lock(&self.shared.log)
            .iter()
            .filter(|l| l.register == register)
            .cloned()
            .collect()
    }

    /// Waits (up to `within`) until `count` requests to `register` have been seen.
    pub fn wait_for_requests(&self, register: Register, count: usize, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while self.requests_to(register).len() < count {
            if Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        true
    }
}

impl Drop for ArmProxy {
    fn drop(&mut self) {
        self.tasks.abort_all();
    }
}

async fn accept(listener: TcpListener, upstream: SocketAddr, shared: Arc<Shared>, command: bool) {
    let mut connections = JoinSet::new();
    loop {
        let Ok((client, _)) = listener.accept().await else {
            tokio::time::sleep(POLL).await;
            continue;
        };
        let Ok(server) = TcpStream::connect(upstream).await else {
            continue;
        };
        let _ = client.set_nodelay(true);
        let _ = server.set_nodelay(true);
        if command {
            connections.spawn(command_connection(client, server, shared.clone()));
        } else {
            connections.spawn(report_connection(client, server, shared.clone()));
        }
    }
}

/// One read of at most `POLL`: `None` on timeout, `Some(0)` at the end of the stream.
async fn read_some(stream: &mut (impl AsyncReadExt + Unpin), buffer: &mut [u8]) -> Option<usize> {
    match tokio::time::timeout(POLL, stream.read(buffer)).await {
        Err(_) => None,
        Ok(Ok(n)) => Some(n),
        Ok(Err(_)) => Some(0),
    }
}

async fn report_connection(mut client: TcpStream, mut server: TcpStream, shared: Arc<Shared>) {
    let mut buffer = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        let fault = *lock(&shared.report);
        if fault == ReportFault::Close {
            let _ = client.shutdown().await;
            return;
        }
        let n = match read_some(&mut server, &mut chunk).await {
            None => continue,
            Some(0) => return,
            Some(n) => n,
        };
        buffer.extend_from_slice(&chunk[..n]);
        // Whole packets: each starts with its length (u32 BE).
        while buffer.len() >= 4 {
            let len = u32::from_be_bytes([buffer[0], buffer[1], buffer[2], buffer[3]]) as usize;
            if len < 4 || buffer.len() < len {
                break;
            }
            let mut packet: Vec<u8> = buffer.drain(..len).collect();
            let fault = *lock(&shared.report);
            match fault {
                ReportFault::Pass => {}
                ReportFault::Stall => continue,
                ReportFault::Close => break,
                ReportFault::Garble => packet[..4].copy_from_slice(&[0xFF, 0xFF, 0x00, 0x07]),
                // Joints are f32 LE from byte 7; joint 2 at 11..15.
                ReportFault::NanJoints => packet[11..15].copy_from_slice(&f32::NAN.to_le_bytes()),
            }
            if client.write_all(&packet).await.is_err() {
                return;
            }
            if fault == ReportFault::Pass {
                *lock(&shared.last_good_report) = Some(Instant::now());
            }
        }
    }
}

async fn command_connection(client: TcpStream, server: TcpStream, shared: Arc<Shared>) {
    let (mut client_read, mut client_write) = client.into_split();
    let (mut server_read, mut server_write) = server.into_split();
    let requests = {
        let shared = shared.clone();
        async move {
            let mut buffer = Vec::new();
            let mut chunk = [0u8; 4096];
            loop {
                if *lock(&shared.command) == CommandFault::Close {
                    return;
                }
                let n = match read_some(&mut client_read, &mut chunk).await {
                    None => continue,
                    Some(0) => return,
                    Some(n) => n,
                };
                let at = Instant::now();
                buffer.extend_from_slice(&chunk[..n]);
                loop {
                    let frame = match RequestFrame::take(&mut buffer) {
                        Ok(Some(frame)) => frame,
                        Ok(None) => break,
                        Err(_) => return,
                    };
                    let fault = *lock(&shared.command);
                    let delivered = fault == CommandFault::Pass;
                    lock(&shared.log).push(Logged {
                        at,
                        register: frame.register,
                        params: frame.params.clone(),
                        delivered,
                    });
                    match fault {
                        CommandFault::Pass => {
                            if server_write.write_all(&frame.encode()).await.is_err() {
                                return;
                            }
                        }
                        CommandFault::Stall => {}
                        CommandFault::Close => return,
                    }
                }
            }
        }
    };
    let replies = async move {
        let mut chunk = [0u8; 4096];
        loop {
            let fault = *lock(&shared.command);
            if fault == CommandFault::Close {
                let _ = client_write.shutdown().await;
                return;
            }
            let n = match read_some(&mut server_read, &mut chunk).await {
                None => continue,
                Some(0) => return,
                Some(n) => n,
            };
            if *lock(&shared.command) == CommandFault::Pass
                && client_write.write_all(&chunk[..n]).await.is_err()
            {
                return;
            }
        }
    };
    // Either direction ending ends the connection (both halves dropped: closed).
    tokio::select! {
        () = requests => {}
        () = replies => {}
    }
}
