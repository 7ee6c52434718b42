//! The async xArm6 driver: one request outstanding at a time on the command port (as the SDK),
//! transaction ids matched, a timeout per command, protocol id 3 with a keep-alive on firmware
//! ≥ 1.8.6, and a background reader of the real-time report (port 30003) that keeps the newest
//! joint state with its arrival time. A lost connection is reported as
//! [`ArmError::ConnectionLost`] until [`XArmDriver::reconnect`] is called.
//!
//! A report with a non-finite joint, pose or torque is dropped and counted, never kept as the
//! state: the state then ages, and the safety layer stops streaming on a stale state (see
//! [`crate::safety`]). Why the reports went quiet (closed, garbled, rejected) is kept for the
//! message ([`Arm::report_problem`]). [`Arm::wait_until_idle`] treats a stop, pause or reset by
//! anyone (states 3 to 6; the SDK reads state ≥ 4 as an emergency stop) as an error.

use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use async_trait::async_trait;
use retarget::geometry::{ArmBase, Flange, Rpy, Tcp, Transform};
use retarget::robots::XArm6Joints;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::{Mutex, watch};
use tokio::task::JoinSet;

use crate::arm::{Arm, ArmError, ArmMode, ArmStateCommand, ArmStateSample, ArmStatus};
use crate::lockstep::DeviceClock;
use crate::xarm::codec::{
    CartesianPose, MoveLineOptions, ProtocolId, Register, ReplyFrame, Request, VersionInfo, f32s,
};
use crate::xarm::codes::{ControllerError, ControllerWarning};
use crate::xarm::report::{ReportKind, ReportStream};

/// How to reach the controller.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    pub host: IpAddr,
    pub command_port: u16,
    pub real_time_port: u16,
    /// Per command (the SDK's 2 s).
    pub command_timeout: Duration,
    /// For motion enable (the SDK's 5 s).
    pub enable_timeout: Duration,
    pub connect_timeout: Duration,
    /// With protocol 3, a get_state is sent after this much silence (the SDK's 30 s).
    pub keepalive_after: Duration,
    /// Polling period of [`Arm::wait_until_idle`].
    pub poll_period: Duration,
    /// What the reports are stamped on and the waits wait on (a simulated rig's lockstep, or
    /// the machine's clock).
    pub clock: DeviceClock,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            host: IpAddr::V4(Ipv4Addr::LOCALHOST),
            command_port: super::COMMAND_PORT,
            real_time_port: super::REAL_TIME_REPORT_PORT,
            command_timeout: Duration::from_secs(2),
            enable_timeout: Duration::from_secs(5),
            connect_timeout: Duration::from_secs(3),
            keepalive_after: Duration::from_secs(30),
            poll_period: Duration::from_millis(20),
            clock: DeviceClock::Wall,
        }
    }
}

impl DriverConfig {
    /// The settings that reach an emulator (which may listen on ports chosen at run time).
    pub fn for_emulator(addresses: &super::emulator::EmulatorAddresses) -> Self {
        Self {
            host: addresses.command.ip(),
            command_port: addresses.command.port(),
            real_time_port: addresses.real_time.port(),
            ..Self::default()
        }
    }
}

struct Link {
    stream: TcpStream,
    buffer: Vec<u8>,
    next_transaction: u16,
    protocol: ProtocolId,
    last_exchange: Instant,
}

struct Inner {
    device: String,
    config: DriverConfig,
    link: Mutex<Option<Link>>,
    lost: AtomicBool,
    latest: watch::Sender<Option<ArmStateSample>>,
    reports: std::sync::Mutex<ReportHealth>,
}

/// What went wrong on the real-time report stream.
#[derive(Debug, Default, Clone)]
struct ReportHealth {
    /// Reports dropped for a non-finite field, on this connection.
    rejected: u64,
    /// Why the stream is not delivering (cleared by the next good report).
    problem: Option<String>,
}

/// The xArm6 driver. Dropping it stops its background tasks and closes its sockets.
pub struct XArmDriver {
    inner: Arc<Inner>,
    version: std::sync::Mutex<VersionInfo>,
    tasks: std::sync::Mutex<JoinSet<()>>,
    latest: watch::Receiver<Option<ArmStateSample>>,
}

impl std::fmt::Debug for XArmDriver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("XArmDriver")
            .field("device", &self.inner.device)
            .finish_non_exhaustive()
    }
}

fn sync_lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Inner {
    fn lost(&self, detail: String) -> ArmError {
        self.lost.store(true, Ordering::SeqCst);
        ArmError::ConnectionLost {
            device: self.device.clone(),
            detail,
        }
    }

    /// One request and its reply.
    async fn transact(&self, request: &Request, timeout: Duration) -> Result<ReplyFrame, ArmError> {
        let mut guard = self.link.lock().await;
        let Some(link) = guard.as_mut() else {
            return Err(ArmError::ConnectionLost {
                device: self.device.clone(),
                detail: "not connected".into(),
            });
        };
        let transaction = link.next_transaction;
        link.next_transaction = if transaction == u16::MAX {
            1
        } else {
            transaction + 1
        };
        let register = request.register();
        let bytes = request.frame(transaction, link.protocol).encode();
        if let Err(e) = link.stream.write_all(&bytes).await {
            *guard = None;
            return Err(self.lost(format!("sending {register}: {e}")));
        }
        let deadline = tokio::time::Instant::now() + timeout;
        let mut chunk = [0u8; 2048];
        loop {
            match ReplyFrame::take(&mut link.buffer) {
                Err(e) => {
                    *guard = None;
                    return Err(ArmError::Codec {
                        device: self.device.clone(),
                        source: e,
                    });
                }
                Ok(Some(reply)) => {
                    if reply.is_feedback() || reply.transaction != transaction {
                        // A feedback packet, or a late reply to a command that timed out.
                        continue;
                    }
                    if reply.protocol != link.protocol || reply.register != register {
                        return Err(ArmError::Protocol {
                            device: self.device.clone(),
                            detail: format!(
                                "reply to {register} (protocol {}) came back as {} (protocol {})",
                                link.protocol.0, reply.register, reply.protocol.0
                            ),
                        });
                    }
                    link.last_exchange = Instant::now();
                    return Ok(reply);
                }
                Ok(None) => {}
            }
            let read = tokio::time::timeout_at(deadline, link.stream.read(&mut chunk)).await;
            match read {
                Err(_) => {
                    return Err(ArmError::Timeout {
                        device: self.device.clone(),
                        register,
                        after: timeout,
                    });
                }
                Ok(Ok(0)) => {
                    *guard = None;
                    return Err(self.lost(format!(
                        "the controller closed the connection during {register}"
                    )));
                }
                Ok(Err(e)) => {
                    *guard = None;
                    return Err(self.lost(format!("reading the reply to {register}: {e}")));
                }
                Ok(Ok(n)) => link.buffer.extend_from_slice(&chunk[..n]),
            }
        }
    }

    async fn error_codes(&self) -> Result<(ControllerError, ControllerWarning), ArmError> {
        let reply = self
            .transact(&Request::GetErrorWarn, self.config.command_timeout)
            .await?;
        match reply.payload.as_slice() {
            [e, w, ..] => Ok((ControllerError(*e), ControllerWarning(*w))),
            _ => Err(self.payload_error(Register::GET_ERROR, 2, reply.payload.len())),
        }
    }

    fn payload_error(&self, register: Register, expected: usize, found: usize) -> ArmError {
        ArmError::Codec {
            device: self.device.clone(),
            source: crate::xarm::CodecError::PayloadSize {
                register,
                expected,
                found,
            },
        }
    }

    /// A command whose reply must carry no error (and, for motion, a ready robot).
    async fn command(
        &self,
        request: &Request,
        motion: bool,
        timeout: Duration,
    ) -> Result<ReplyFrame, ArmError> {
        let reply = self.transact(request, timeout).await?;
        let status = reply.status;
        if status.error() {
            let (error, warning) = self.error_codes().await?;
            return Err(ArmError::Controller {
                device: self.device.clone(),
                error,
                warning,
            });
        }
        if status.invalid() {
            return Err(ArmError::Rejected {
                device: self.device.clone(),
                register: reply.register,
                status: status.0,
            });
        }
        if motion && status.not_ready() {
            let state = self.state().await.unwrap_or(0);
            return Err(ArmError::NotReady {
                device: self.device.clone(),
                register: reply.register,
                state,
            });
        }
        Ok(reply)
    }

    async fn state(&self) -> Result<u8, ArmError> {
        let reply = self
            .transact(&Request::GetState, self.config.command_timeout)
            .await?;
        reply
            .payload
            .first()
            .copied()
            .ok_or_else(|| self.payload_error(Register::GET_STATE, 1, 0))
    }

    async fn floats(&self, request: Request, count: usize) -> Result<Vec<f32>, ArmError> {
        let reply = self
            .command(&request, false, self.config.command_timeout)
            .await?;
        if reply.payload.len() < 4 * count {
            return Err(self.payload_error(reply.register, 4 * count, reply.payload.len()));
        }
        Ok(f32s(&reply.payload[..4 * count]))
    }
}

fn pose_to_wire(pose: &Transform<ArmBase, Tcp>) -> CartesianPose {
    let t = pose.translation();
    CartesianPose {
        position: [t.x, t.y, t.z],
        rpy: pose.rpy().to_array(),
    }
}

fn pose_from_wire(pose: &CartesianPose) -> Transform<ArmBase, Tcp> {
    let [r, p, y] = pose.rpy;
    Transform::from_rpy(pose.position.into(), Rpy::new(r, p, y))
}

fn joints7(q: &XArm6Joints) -> [f64; 7] {
    let q = q.0;
    [q[0], q[1], q[2], q[3], q[4], q[5], 0.0]
}

impl XArmDriver {
    /// Connects, reads the version (the SDK's only handshake), checks that it is a 6-axis arm,
    /// and starts the real-time reader (and, with protocol 3, the keep-alive).
    pub async fn connect(config: DriverConfig) -> Result<Self, ArmError> {
        let device = format!("xArm6 at {}", config.host);
        let (tx, rx) = watch::channel(None);
        let inner = Arc::new(Inner {
            device,
            config,
            link: Mutex::new(None),
            lost: AtomicBool::new(false),
            latest: tx,
            reports: std::sync::Mutex::new(ReportHealth::default()),
        });
        let placeholder = VersionInfo {
            axis: 0,
            robot_type: 0,
            arm_sn: String::new(),
            control_box_sn: String::new(),
            major: 0,
            minor: 0,
            revision: 0,
        };
        let driver = Self {
            inner,
            version: std::sync::Mutex::new(placeholder),
            tasks: std::sync::Mutex::new(JoinSet::new()),
            latest: rx,
        };
        driver.open().await?;
        Ok(driver)
    }

    async fn open(&self) -> Result<(), ArmError> {
        let inner = &self.inner;
        let config = &inner.config;
        let address = SocketAddr::new(config.host, config.command_port);
        let stream = tokio::time::timeout(config.connect_timeout, TcpStream::connect(address))
            .await
            .map_err(|_| ArmError::Io {
                device: inner.device.clone(),
                source: std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    format!(
                        "no answer from {address} within {:?}",
                        config.connect_timeout
                    ),
                ),
            })?
            .map_err(|e| ArmError::Io {
                device: inner.device.clone(),
                source: std::io::Error::new(e.kind(), format!("cannot connect to {address}: {e}")),
            })?;
        let _ = stream.set_nodelay(true);
        *inner.link.lock().await = Some(Link {
            stream,
            buffer: Vec::new(),
            next_transaction: 1,
            protocol: ProtocolId::PRIVATE,
            last_exchange: Instant::now(),
        });
        inner.lost.store(false, Ordering::SeqCst);

        let reply = inner
            .transact(&Request::GetVersion, config.command_timeout)
            .await?;
        let version = VersionInfo::decode(&reply.payload).map_err(|source| ArmError::Codec {
            device: inner.device.clone(),
            source,
        })?;
        if version.axis != 6 {
            return Err(ArmError::Unsupported {
                device: inner.device.clone(),
                detail: format!(
                    "it reports {} axes (version {version:?}); this driver drives the xArm6",
                    version.axis
                ),
            });
        }
        let keepalive = version.at_least(1, 8, 6);
        if keepalive && let Some(link) = inner.link.lock().await.as_mut() {
            link.protocol = ProtocolId::PRIVATE_KEEPALIVE;
        }
        *sync_lock(&self.version) = version;

        *sync_lock(&inner.reports) = ReportHealth::default();
        let reader = real_time_reader(inner.clone()).await?;
        let mut tasks = sync_lock(&self.tasks);
        tasks.abort_all();
        tasks.spawn(reader);
        if keepalive {
            tasks.spawn(keep_alive(inner.clone()));
        }
        Ok(())
    }

    /// Drops the current connection (if any) and connects again, with the handshake.
    pub async fn reconnect(&self) -> Result<(), ArmError> {
        sync_lock(&self.tasks).abort_all();
        *self.inner.link.lock().await = None;
        self.open().await
    }

    /// True once the connection was lost (until [`reconnect`](Self::reconnect)).
    pub fn connection_lost(&self) -> bool {
        self.inner.lost.load(Ordering::SeqCst)
    }

    pub fn version(&self) -> VersionInfo {
        sync_lock(&self.version).clone()
    }

    /// Real-time reports dropped on this connection because a field was not a finite number.
    pub fn rejected_reports(&self) -> u64 {
        sync_lock(&self.inner.reports).rejected
    }

    /// Sends a raw request and returns the reply, status included (for tools and benchmarks).
    pub async fn request(&self, request: &Request) -> Result<ReplyFrame, ArmError> {
        self.inner
            .transact(request, self.inner.config.command_timeout)
            .await
    }
}

/// Connects to the real-time report port and returns the task that keeps the newest sample.
async fn real_time_reader(
    inner: Arc<Inner>,
) -> Result<impl Future<Output = ()> + Send + 'static, ArmError> {
    let address = SocketAddr::new(inner.config.host, inner.config.real_time_port);
    let clock = inner.config.clock.clone();
    // On a lockstep, the emulator's report stream becomes an actor when it accepts us: time
    // waits for that (it counts the connection as handled).
    clock.sent();
    let connected = tokio::time::timeout(inner.config.connect_timeout, TcpStream::connect(address))
        .await
        .map_err(|_| ArmError::Io {
            device: inner.device.clone(),
            source: std::io::Error::new(
                std::io::ErrorKind::TimedOut,
                format!("no answer from the real-time report port {address}"),
            ),
        })
        .map(|r| {
            r.map_err(|e| ArmError::Io {
                device: inner.device.clone(),
                source: std::io::Error::new(
                    e.kind(),
                    format!("cannot connect to the real-time report port {address}: {e}"),
                ),
            })
        })
        .and_then(|r| r);
    let mut stream = match connected {
        Ok(stream) => stream,
        Err(e) => {
            // Nobody accepted: nothing will be handled.
            clock.handled();
            return Err(e);
        }
    };
    Ok(async move {
        let mut reports = ReportStream::new(ReportKind::RealTime);
        let mut chunk = [0u8; 4096];
        let mut sequence = 0u64;
        let ended = |detail: String| {
            sync_lock(&inner.reports).problem = Some(detail.clone());
            inner.lost(detail);
        };
        loop {
            let n = match stream.read(&mut chunk).await {
                Ok(0) => {
                    ended(format!("the real-time report stream from {address} closed"));
                    return;
                }
                Err(e) => {
                    ended(format!("reading the real-time reports from {address}: {e}"));
                    return;
                }
                Ok(n) => n,
            };
            let received = clock.now();
            reports.push(&chunk[..n]);
            loop {
                match reports.next_report() {
                    Ok(Some(report)) => {
                        // Taken in (a lockstep's time waits for each report sent).
                        let _handled = Handled(&clock);
                        let c = report.common;
                        if let Some(field) = c.first_non_finite() {
                            let mut health = sync_lock(&inner.reports);
                            health.rejected += 1;
                            let text = format!(
                                "{} real-time reports rejected, the last with {field}",
                                health.rejected
                            );
                            if health.rejected == 1 {
                                tracing::warn!("{}: {text}", inner.device);
                            }
                            health.problem = Some(text);
                            continue;
                        }
                        sequence += 1;
                        sync_lock(&inner.reports).problem = None;
                        let mut joints = [0.0; 6];
                        joints.copy_from_slice(&c.joints[..6]);
                        let mut torques = [0.0; 6];
                        torques.copy_from_slice(&c.torques[..6]);
                        inner.latest.send_replace(Some(ArmStateSample {
                            joints: XArm6Joints(joints),
                            tcp: pose_from_wire(&c.pose),
                            torques,
                            state: c.state,
                            mode: c.mode,
                            received,
                            sequence,
                        }));
                    }
                    Ok(None) => break,
                    Err(e) => {
                        ended(format!("a garbled real-time report from {address}: {e}"));
                        return;
                    }
                }
            }
        }
    })
}

/// Marks a report as handled when dropped (see [`DeviceClock::handled`]).
struct Handled<'a>(&'a DeviceClock);

impl Drop for Handled<'_> {
    fn drop(&mut self) {
        self.0.handled();
    }
}

async fn keep_alive(inner: Arc<Inner>) {
    let check = (inner.config.keepalive_after / 3).max(Duration::from_millis(100));
    loop {
        tokio::time::sleep(check).await;
        let idle = match inner.link.lock().await.as_ref() {
            Some(link) => link.last_exchange.elapsed(),
            None => return,
        };
        if idle >= inner.config.keepalive_after
            && inner
                .transact(&Request::GetState, inner.config.command_timeout)
                .await
                .is_err()
        {
            return;
        }
    }
}

#[async_trait]
impl Arm for XArmDriver {
    fn device(&self) -> &str {
        &self.inner.device
    }

    async fn motion_enable(&self, enable: bool) -> Result<(), ArmError> {
        let request = Request::MotionEnable { servo: 8, enable };
        self.inner
            .command(&request, false, self.inner.config.enable_timeout)
            .await?;
        Ok(())
    }

    async fn set_mode(&self, mode: ArmMode) -> Result<(), ArmError> {
        let detection = self.version().at_least(1, 10, 0).then_some(0);
        let request = Request::SetMode {
            mode: mode as u8,
            detection,
        };
        self.inner
            .command(&request, false, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn set_state(&self, state: ArmStateCommand) -> Result<(), ArmError> {
        let request = Request::SetState(state as u8);
        // Stopping must work in any state, errors included.
        let reply = self
            .inner
            .transact(&request, self.inner.config.command_timeout)
            .await?;
        if state != ArmStateCommand::Stop && reply.status.error() {
            let (error, warning) = self.inner.error_codes().await?;
            return Err(ArmError::Controller {
                device: self.inner.device.clone(),
                error,
                warning,
            });
        }
        Ok(())
    }

    async fn status(&self) -> Result<ArmStatus, ArmError> {
        let state = self.inner.state().await?;
        let (error, warning) = self.inner.error_codes().await?;
        let reply = self
            .inner
            .transact(&Request::GetCmdNum, self.inner.config.command_timeout)
            .await?;
        let cmdnum = match reply.payload.as_slice() {
            [a, b, ..] => u16::from_be_bytes([*a, *b]),
            _ => {
                return Err(self
                    .inner
                    .payload_error(Register::GET_CMDNUM, 2, reply.payload.len()));
            }
        };
        Ok(ArmStatus {
            state,
            error,
            warning,
            cmdnum,
        })
    }

    async fn move_joints(
        &self,
        target: &XArm6Joints,
        speed: f64,
        acceleration: f64,
    ) -> Result<(), ArmError> {
        let request = Request::MoveJoint {
            joints: joints7(target),
            speed,
            acceleration,
            move_time: 0.0,
            only_check: None,
        };
        self.inner
            .command(&request, true, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn move_line(
        &self,
        target: &Transform<ArmBase, Tcp>,
        speed: f64,
        acceleration: f64,
    ) -> Result<(), ArmError> {
        let common = self.version().at_least(1, 11, 100);
        let request = Request::MoveLine {
            pose: pose_to_wire(target),
            speed,
            acceleration,
            move_time: 0.0,
            options: common.then_some(MoveLineOptions {
                radius: -0.001,
                coord: 0,
                axis_angle: false,
                only_check: 0,
                motion_type: None,
            }),
        };
        let timeout = if common {
            Duration::from_secs(10)
        } else {
            self.inner.config.command_timeout
        };
        self.inner.command(&request, true, timeout).await?;
        Ok(())
    }

    async fn wait_until_idle(&self, timeout: Duration) -> Result<(), ArmError> {
        let clock = &self.inner.config.clock;
        let deadline = clock.now() + timeout;
        loop {
            let state = self.inner.state().await?;
            let (error, warning) = self.inner.error_codes().await?;
            if error.is_set() {
                return Err(ArmError::Controller {
                    device: self.inner.device.clone(),
                    error,
                    warning,
                });
            }
            match state {
                1 => {}
                0 | 2 => return Ok(()),
                _ => {
                    return Err(ArmError::Stopped {
                        device: self.inner.device.clone(),
                        state,
                    });
                }
            }
            if clock.now() >= deadline {
                return Err(ArmError::Timeout {
                    device: self.inner.device.clone(),
                    register: Register::GET_STATE,
                    after: timeout,
                });
            }
            clock.sleep(self.inner.config.poll_period).await;
        }
    }

    async fn servo_joints(&self, target: &XArm6Joints) -> Result<(), ArmError> {
        let request = Request::ServoJ {
            joints: joints7(target),
            speed: 0.0,
            acceleration: 0.0,
            move_time: 0.0,
        };
        self.inner
            .command(&request, true, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn servo_cartesian(&self, target: &Transform<ArmBase, Tcp>) -> Result<(), ArmError> {
        let request = Request::ServoCart {
            pose: pose_to_wire(target),
            speed: 0.0,
            acceleration: 0.0,
            tool_frame: false,
        };
        self.inner
            .command(&request, true, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn joints(&self) -> Result<XArm6Joints, ArmError> {
        let v = self
            .inner
            .floats(Request::GetJointPos { num: None }, 7)
            .await?;
        Ok(XArm6Joints(
            [v[0], v[1], v[2], v[3], v[4], v[5]].map(f64::from),
        ))
    }

    async fn tcp_pose(&self) -> Result<Transform<ArmBase, Tcp>, ArmError> {
        let v = self.inner.floats(Request::GetTcpPose, 6).await?;
        Ok(pose_from_wire(&CartesianPose::from_wire(&v)))
    }

    async fn set_tcp_offset(&self, offset: &Transform<Flange, Tcp>) -> Result<(), ArmError> {
        let t = offset.translation();
        let pose = CartesianPose {
            position: [t.x, t.y, t.z],
            rpy: offset.rpy().to_array(),
        };
        self.inner
            .command(
                &Request::SetTcpOffset(pose),
                false,
                self.inner.config.command_timeout,
            )
            .await?;
        Ok(())
    }

    async fn set_collision_sensitivity(&self, level: u8) -> Result<(), ArmError> {
        let request = Request::SetCollisionSensitivity(level.min(5));
        self.inner
            .command(&request, false, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn clean_error(&self) -> Result<(), ArmError> {
        self.inner
            .transact(&Request::CleanError, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn clean_warning(&self) -> Result<(), ArmError> {
        self.inner
            .transact(&Request::CleanWarn, self.inner.config.command_timeout)
            .await?;
        Ok(())
    }

    async fn stop(&self) -> Result<(), ArmError> {
        self.set_state(ArmStateCommand::Stop).await
    }

    fn latest_state(&self) -> Option<ArmStateSample> {
        *self.latest.borrow()
    }

    fn clock(&self) -> DeviceClock {
        self.inner.config.clock.clone()
    }

    fn report_problem(&self) -> Option<String> {
        sync_lock(&self.inner.reports).problem.clone()
    }
}

impl Drop for XArmDriver {
    fn drop(&mut self) {
        sync_lock(&self.tasks).abort_all();
    }
}
