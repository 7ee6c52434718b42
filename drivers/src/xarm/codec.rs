//! The xArm controller's private command protocol on port 502: frames, registers, the status
//! byte, and typed requests in SI units.
//!
//! Request: `tid u16 BE | protocol u16 BE | length u16 BE (= 1 + N) | register u8 | N bytes`.
//! Reply: `tid | protocol | length (= 2 + M) | register | status u8 | M bytes`. Header fields and
//! u16 payload values are big-endian; f32 and i32 parameters are little-endian. On the wire
//! lengths are millimetres and angles radians; here they are metres and radians, converted in this
//! module only.

use std::fmt;

use crate::xarm::CodecError;

/// Bytes before the register: transaction id, protocol id, length.
pub const HEADER_LEN: usize = 6;
/// No legitimate frame comes near this; a longer length field means the stream is garbage.
pub const MAX_FRAME_LEN: usize = 4096;

const MM_PER_M: f64 = 1000.0;

/// A register (command id).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Register(pub u8);

macro_rules! registers {
    ($($name:ident = $value:literal,)*) => {
        impl Register {
            $(pub const $name: Register = Register($value);)*

            /// The SDK's name of the register, if it is one we know.
            pub fn name(self) -> Option<&'static str> {
                match self.0 {
                    $($value => Some(stringify!($name)),)*
                    _ => None,
                }
            }
        }
    };
}

registers! {
    GET_VERSION = 1,
    GET_ROBOT_SN = 2,
    GET_REPORT_TAU_OR_I = 5,
    SYSTEM_CONTROL = 10,
    MOTION_EN = 11,
    SET_STATE = 12,
    GET_STATE = 13,
    GET_CMDNUM = 14,
    GET_ERROR = 15,
    CLEAN_ERR = 16,
    CLEAN_WAR = 17,
    SET_BRAKE = 18,
    SET_MODE = 19,
    MOVE_LINE = 21,
    MOVE_LINEB = 22,
    MOVE_JOINT = 23,
    MOVE_JOINTB = 24,
    MOVE_HOME = 25,
    SLEEP_INSTT = 26,
    MOVE_SERVOJ = 29,
    MOVE_SERVO_CART = 30,
    SET_TCP_JERK = 31,
    SET_TCP_MAXACC = 32,
    SET_JOINT_JERK = 33,
    SET_JOINT_MAXACC = 34,
    SET_TCP_OFFSET = 35,
    SET_LOAD_PARAM = 36,
    SET_COLLIS_SENS = 37,
    SET_TEACH_SENS = 38,
    GET_TCP_POSE = 41,
    GET_JOINT_POS = 42,
    GET_IK = 43,
    GET_FK = 44,
    GET_JOINT_TAU = 55,
    SET_FEEDBACK_TYPE = 254,
    FEEDBACK_CHECK = 253,
}

impl fmt::Debug for Register {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(name) => write!(f, "{}({})", name, self.0),
            None => write!(f, "Register({})", self.0),
        }
    }
}

impl fmt::Display for Register {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self, f)
    }
}

/// The protocol id of the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ProtocolId(pub u16);

impl ProtocolId {
    /// Standard Modbus-TCP (not spoken here).
    pub const MODBUS: ProtocolId = ProtocolId(0);
    /// The SDK's optional legacy heartbeat frame (`00 00 00 01 00 02 00 00`); never answered.
    pub const HEARTBEAT: ProtocolId = ProtocolId(1);
    /// The private protocol.
    pub const PRIVATE: ProtocolId = ProtocolId(2);
    /// The private protocol from a client that keeps the link alive (firmware ≥ 1.8.6).
    pub const PRIVATE_KEEPALIVE: ProtocolId = ProtocolId(3);
}

/// The status byte of a reply.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Status(pub u8);

impl Status {
    /// The result is invalid / execution failed.
    pub const INVALID: u8 = 0x08;
    /// The robot cannot move (state 4 or 5, motors disabled).
    pub const NOT_READY: u8 = 0x10;
    /// A warning is active.
    pub const WARNING: u8 = 0x20;
    /// An error is active.
    pub const ERROR: u8 = 0x40;

    pub fn invalid(self) -> bool {
        self.0 & Self::INVALID != 0
    }
    pub fn not_ready(self) -> bool {
        self.0 & Self::NOT_READY != 0
    }
    pub fn warning(self) -> bool {
        self.0 & Self::WARNING != 0
    }
    pub fn error(self) -> bool {
        self.0 & Self::ERROR != 0
    }
}

impl fmt::Debug for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut flags = Vec::new();
        for (set, name) in [
            (self.invalid(), "invalid"),
            (self.not_ready(), "not-ready"),
            (self.warning(), "warning"),
            (self.error(), "error"),
        ] {
            if set {
                flags.push(name);
            }
        }
        write!(f, "Status(0x{:02X} {})", self.0, flags.join("|"))
    }
}

/// A frame as it arrives from the client.
#[derive(Debug, Clone, PartialEq)]
pub struct RequestFrame {
    pub transaction: u16,
    pub protocol: ProtocolId,
    pub register: Register,
    pub params: Vec<u8>,
}

/// A frame as the controller sends it back.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplyFrame {
    pub transaction: u16,
    pub protocol: ProtocolId,
    pub register: Register,
    pub status: Status,
    pub payload: Vec<u8>,
}

/// The length of the first complete frame in `buffer`, `None` while more bytes are needed.
/// `min_body` is 1 for requests (the register) and 2 for replies (register and status).
fn frame_length(buffer: &[u8], min_body: usize) -> Result<Option<usize>, CodecError> {
    if buffer.len() < HEADER_LEN {
        return Ok(None);
    }
    let body = u16::from_be_bytes([buffer[4], buffer[5]]) as usize;
    if body < min_body || HEADER_LEN + body > MAX_FRAME_LEN {
        return Err(CodecError::FrameLength {
            length: body,
            min: min_body,
            max: MAX_FRAME_LEN - HEADER_LEN,
        });
    }
    Ok((buffer.len() >= HEADER_LEN + body).then_some(HEADER_LEN + body))
}

fn header(transaction: u16, protocol: ProtocolId, body_len: usize, out: &mut Vec<u8>) {
    out.extend_from_slice(&transaction.to_be_bytes());
    out.extend_from_slice(&protocol.0.to_be_bytes());
    out.extend_from_slice(&(body_len as u16).to_be_bytes());
}

impl RequestFrame {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_LEN + 1 + self.params.len());
        header(
            self.transaction,
            self.protocol,
            1 + self.params.len(),
            &mut out,
        );
        out.push(self.register.0);
        out.extend_from_slice(&self.params);
        out
    }

    /// Takes the first complete request off the front of `buffer`: `Ok(None)` while incomplete.
    /// A length field out of range is an error (the stream cannot be resynchronised).
    pub fn take(buffer: &mut Vec<u8>) -> Result<Option<Self>, CodecError> {
        let Some(len) = frame_length(buffer, 1)? else {
            return Ok(None);
        };
        let frame = Self {
            transaction: u16::from_be_bytes([buffer[0], buffer[1]]),
            protocol: ProtocolId(u16::from_be_bytes([buffer[2], buffer[3]])),
            register: Register(buffer[6]),
            params: buffer[7..len].to_vec(),
        };
        buffer.drain(..len);
        Ok(Some(frame))
    }
}

impl ReplyFrame {
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_LEN + 2 + self.payload.len());
        header(
            self.transaction,
            self.protocol,
            2 + self.payload.len(),
            &mut out,
        );
        out.push(self.register.0);
        out.push(self.status.0);
        out.extend_from_slice(&self.payload);
        out
    }

    /// Takes the first complete reply off the front of `buffer`, as [`RequestFrame::take`].
    pub fn take(buffer: &mut Vec<u8>) -> Result<Option<Self>, CodecError> {
        let Some(len) = frame_length(buffer, 2)? else {
            return Ok(None);
        };
        let frame = Self {
            transaction: u16::from_be_bytes([buffer[0], buffer[1]]),
            protocol: ProtocolId(u16::from_be_bytes([buffer[2], buffer[3]])),
            register: Register(buffer[6]),
            status: Status(buffer[7]),
            payload: buffer[8..len].to_vec(),
        };
        buffer.drain(..len);
        Ok(Some(frame))
    }

    /// A feedback packet (byte 6 = 0xFF) rather than a reply to a command.
    pub fn is_feedback(&self) -> bool {
        self.register.0 == 0xFF
    }
}

/// A Cartesian pose as the controller takes it: position in metres, orientation as roll, pitch,
/// yaw in radians (R = Rz(yaw)·Ry(pitch)·Rx(roll)). In move_line, +∞ in a coordinate means "keep
/// the current value" (firmware ≥ 2.4.101).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CartesianPose {
    pub position: [f64; 3],
    pub rpy: [f64; 3],
}

impl CartesianPose {
    /// Six wire values: x, y, z in mm, roll, pitch, yaw in rad.
    pub fn to_wire(&self) -> [f32; 6] {
        let p = self.position;
        let r = self.rpy;
        [
            (p[0] * MM_PER_M) as f32,
            (p[1] * MM_PER_M) as f32,
            (p[2] * MM_PER_M) as f32,
            r[0] as f32,
            r[1] as f32,
            r[2] as f32,
        ]
    }

    pub fn from_wire(v: &[f32]) -> Self {
        Self {
            position: [
                v[0] as f64 / MM_PER_M,
                v[1] as f64 / MM_PER_M,
                v[2] as f64 / MM_PER_M,
            ],
            rpy: [v[3] as f64, v[4] as f64, v[5] as f64],
        }
    }
}

/// The firmware ≥ 1.11.100 tail of move_line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveLineOptions {
    /// Blend radius in metres; negative for a plain line.
    pub radius: f64,
    /// 0 base frame, 1 tool frame.
    pub coord: u8,
    pub axis_angle: bool,
    pub only_check: u8,
    pub motion_type: Option<u8>,
}

/// The requests the driver sends and the emulator understands, in SI units.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    GetVersion,
    GetRobotSn,
    /// `servo` 1–7, or 8 for all joints.
    MotionEnable {
        servo: u8,
        enable: bool,
    },
    /// 0 run, 3 pause, 4 stop, 6 decelerated stop.
    SetState(u8),
    GetState,
    GetCmdNum,
    GetErrorWarn,
    CleanError,
    CleanWarn,
    SetMode {
        mode: u8,
        /// Sent by firmware ≥ 1.10.0 clients.
        detection: Option<u8>,
    },
    /// Queued linear move; speed m/s, acceleration m/s².
    MoveLine {
        pose: CartesianPose,
        speed: f64,
        acceleration: f64,
        move_time: f64,
        /// `None` for the legacy 9-float form.
        options: Option<MoveLineOptions>,
    },
    /// Queued joint move; speed rad/s, acceleration rad/s².
    MoveJoint {
        joints: [f64; 7],
        speed: f64,
        acceleration: f64,
        move_time: f64,
        only_check: Option<u8>,
    },
    /// Mode-1 joint target (the latest one wins); speed and acceleration are ignored.
    ServoJ {
        joints: [f64; 7],
        speed: f64,
        acceleration: f64,
        move_time: f64,
    },
    /// Mode-1 Cartesian target; `tool_frame` false for the base frame.
    ServoCart {
        pose: CartesianPose,
        speed: f64,
        acceleration: f64,
        tool_frame: bool,
    },
    SetTcpOffset(CartesianPose),
    /// 0 (off) … 5.
    SetCollisionSensitivity(u8),
    GetTcpPose,
    GetJointPos {
        /// With a count (firmware ≥ 1.9.110): positions [, velocities [, efforts]].
        num: Option<u8>,
    },
    GetJointTorques,
    SetFeedbackType(u8),
    FeedbackCheck,
    /// Any other register, passed through.
    Other {
        register: Register,
        params: Vec<u8>,
    },
}

fn put_f32s(out: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// Little-endian f32s from a byte slice whose length is a multiple of 4.
pub fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Encodes f32s little-endian.
pub fn f32_bytes(values: &[f32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(4 * values.len());
    put_f32s(&mut out, values);
    out
}

fn joints_wire(joints: &[f64; 7]) -> [f32; 7] {
    joints.map(|q| q as f32)
}

fn joints_from_wire(v: &[f32]) -> [f64; 7] {
    let mut q = [0.0; 7];
    for (o, x) in q.iter_mut().zip(v) {
        *o = *x as f64;
    }
    q
}

impl Request {
    pub fn register(&self) -> Register {
        match self {
            Request::GetVersion => Register::GET_VERSION,
            Request::GetRobotSn => Register::GET_ROBOT_SN,
            Request::MotionEnable { .. } => Register::MOTION_EN,
            Request::SetState(_) => Register::SET_STATE,
            Request::GetState => Register::GET_STATE,
            Request::GetCmdNum => Register::GET_CMDNUM,
            Request::GetErrorWarn => Register::GET_ERROR,
            Request::CleanError => Register::CLEAN_ERR,
            Request::CleanWarn => Register::CLEAN_WAR,
            Request::SetMode { .. } => Register::SET_MODE,
            Request::MoveLine { .. } => Register::MOVE_LINE,
            Request::MoveJoint { .. } => Register::MOVE_JOINT,
            Request::ServoJ { .. } => Register::MOVE_SERVOJ,
            Request::ServoCart { .. } => Register::MOVE_SERVO_CART,
            Request::SetTcpOffset(_) => Register::SET_TCP_OFFSET,
            Request::SetCollisionSensitivity(_) => Register::SET_COLLIS_SENS,
            Request::GetTcpPose => Register::GET_TCP_POSE,
            Request::GetJointPos { .. } => Register::GET_JOINT_POS,
            Request::GetJointTorques => Register::GET_JOINT_TAU,
            Request::SetFeedbackType(_) => Register::SET_FEEDBACK_TYPE,
            Request::FeedbackCheck => Register::FEEDBACK_CHECK,
            Request::Other { register, .. } => *register,
        }
    }

    /// The parameter bytes after the register.
    pub fn params(&self) -> Vec<u8> {
        let mut out = Vec::new();
        match self {
            Request::GetVersion
            | Request::GetRobotSn
            | Request::GetState
            | Request::GetCmdNum
            | Request::GetErrorWarn
            | Request::CleanError
            | Request::CleanWarn
            | Request::GetTcpPose
            | Request::GetJointTorques
            | Request::FeedbackCheck => {}
            Request::MotionEnable { servo, enable } => out.extend([*servo, u8::from(*enable)]),
            Request::SetState(s) => out.push(*s),
            Request::SetMode { mode, detection } => {
                out.push(*mode);
                out.extend(detection);
            }
            Request::MoveLine {
                pose,
                speed,
                acceleration,
                move_time,
                options,
            } => {
                put_f32s(&mut out, &pose.to_wire());
                put_f32s(
                    &mut out,
                    &[
                        (speed * MM_PER_M) as f32,
                        (acceleration * MM_PER_M) as f32,
                        *move_time as f32,
                    ],
                );
                if let Some(o) = options {
                    put_f32s(&mut out, &[(o.radius * MM_PER_M) as f32]);
                    out.extend([o.coord, u8::from(o.axis_angle), o.only_check]);
                    out.extend(o.motion_type);
                }
            }
            Request::MoveJoint {
                joints,
                speed,
                acceleration,
                move_time,
                only_check,
            } => {
                put_f32s(&mut out, &joints_wire(joints));
                put_f32s(
                    &mut out,
                    &[*speed as f32, *acceleration as f32, *move_time as f32],
                );
                out.extend(only_check);
            }
            Request::ServoJ {
                joints,
                speed,
                acceleration,
                move_time,
            } => {
                put_f32s(&mut out, &joints_wire(joints));
                put_f32s(
                    &mut out,
                    &[*speed as f32, *acceleration as f32, *move_time as f32],
                );
            }
            Request::ServoCart {
                pose,
                speed,
                acceleration,
                tool_frame,
            } => {
                put_f32s(&mut out, &pose.to_wire());
                put_f32s(
                    &mut out,
                    &[
                        (speed * MM_PER_M) as f32,
                        (acceleration * MM_PER_M) as f32,
                        if *tool_frame { 1.0 } else { 0.0 },
                    ],
                );
            }
            Request::SetTcpOffset(pose) => put_f32s(&mut out, &pose.to_wire()),
            Request::SetCollisionSensitivity(s) => out.push(*s),
            Request::GetJointPos { num } => out.extend(num),
            Request::SetFeedbackType(t) => out.push(*t),
            Request::Other { params, .. } => out.extend_from_slice(params),
        }
        out
    }

    /// The whole request frame.
    pub fn frame(&self, transaction: u16, protocol: ProtocolId) -> RequestFrame {
        RequestFrame {
            transaction,
            protocol,
            register: self.register(),
            params: self.params(),
        }
    }

    /// Decodes the parameters of a known register; unknown registers become [`Request::Other`].
    /// A known register with a parameter size no SDK version sends is an error naming both.
    pub fn decode(register: Register, params: &[u8]) -> Result<Self, CodecError> {
        let bad = |expected: &'static str| CodecError::ParamSize {
            register,
            expected,
            found: params.len(),
        };
        let no_params = |req: Request| {
            if params.is_empty() {
                Ok(req)
            } else {
                Err(bad("0"))
            }
        };
        match register {
            Register::GET_VERSION => no_params(Request::GetVersion),
            Register::GET_ROBOT_SN => no_params(Request::GetRobotSn),
            Register::GET_STATE => no_params(Request::GetState),
            Register::GET_CMDNUM => no_params(Request::GetCmdNum),
            Register::GET_ERROR => no_params(Request::GetErrorWarn),
            Register::CLEAN_ERR => no_params(Request::CleanError),
            Register::CLEAN_WAR => no_params(Request::CleanWarn),
            Register::GET_TCP_POSE => no_params(Request::GetTcpPose),
            Register::GET_JOINT_TAU => no_params(Request::GetJointTorques),
            Register::FEEDBACK_CHECK => no_params(Request::FeedbackCheck),
            Register::MOTION_EN => match params {
                [servo, enable] => Ok(Request::MotionEnable {
                    servo: *servo,
                    enable: *enable != 0,
                }),
                _ => Err(bad("2")),
            },
            Register::SET_STATE => match params {
                [s] => Ok(Request::SetState(*s)),
                _ => Err(bad("1")),
            },
            Register::SET_MODE => match params {
                [mode] => Ok(Request::SetMode {
                    mode: *mode,
                    detection: None,
                }),
                [mode, detection] => Ok(Request::SetMode {
                    mode: *mode,
                    detection: Some(*detection),
                }),
                _ => Err(bad("1 or 2")),
            },
            Register::MOVE_LINE => {
                let v = f32s(&params[..params.len().min(40) / 4 * 4]);
                match params.len() {
                    36..=38 => Ok(Request::MoveLine {
                        pose: CartesianPose::from_wire(&v[..6]),
                        speed: v[6] as f64 / MM_PER_M,
                        acceleration: v[7] as f64 / MM_PER_M,
                        move_time: v[8] as f64,
                        options: None,
                    }),
                    43 | 44 => Ok(Request::MoveLine {
                        pose: CartesianPose::from_wire(&v[..6]),
                        speed: v[6] as f64 / MM_PER_M,
                        acceleration: v[7] as f64 / MM_PER_M,
                        move_time: v[8] as f64,
                        options: Some(MoveLineOptions {
                            radius: v[9] as f64 / MM_PER_M,
                            coord: params[40],
                            axis_angle: params[41] != 0,
                            only_check: params[42],
                            motion_type: params.get(43).copied(),
                        }),
                    }),
                    _ => Err(bad("36, 37, 38, 43 or 44")),
                }
            }
            Register::MOVE_JOINT => match params.len() {
                40 | 41 => {
                    let v = f32s(&params[..40]);
                    Ok(Request::MoveJoint {
                        joints: joints_from_wire(&v[..7]),
                        speed: v[7] as f64,
                        acceleration: v[8] as f64,
                        move_time: v[9] as f64,
                        only_check: params.get(40).copied(),
                    })
                }
                _ => Err(bad("40 or 41")),
            },
            Register::MOVE_SERVOJ => match params.len() {
                40 => {
                    let v = f32s(params);
                    Ok(Request::ServoJ {
                        joints: joints_from_wire(&v[..7]),
                        speed: v[7] as f64,
                        acceleration: v[8] as f64,
                        move_time: v[9] as f64,
                    })
                }
                _ => Err(bad("40")),
            },
            Register::MOVE_SERVO_CART => match params.len() {
                36 => {
                    let v = f32s(params);
                    Ok(Request::ServoCart {
                        pose: CartesianPose::from_wire(&v[..6]),
                        speed: v[6] as f64 / MM_PER_M,
                        acceleration: v[7] as f64 / MM_PER_M,
                        tool_frame: v[8] != 0.0,
                    })
                }
                _ => Err(bad("36")),
            },
            Register::SET_TCP_OFFSET => match params.len() {
                24 => Ok(Request::SetTcpOffset(CartesianPose::from_wire(&f32s(
                    params,
                )))),
                _ => Err(bad("24")),
            },
            Register::SET_COLLIS_SENS => match params {
                [s] => Ok(Request::SetCollisionSensitivity(*s)),
                _ => Err(bad("1")),
            },
            Register::GET_JOINT_POS => match params {
                [] => Ok(Request::GetJointPos { num: None }),
                [n] => Ok(Request::GetJointPos { num: Some(*n) }),
                _ => Err(bad("0 or 1")),
            },
            Register::SET_FEEDBACK_TYPE => match params {
                [t] => Ok(Request::SetFeedbackType(*t)),
                _ => Err(bad("1")),
            },
            _ => Ok(Request::Other {
                register,
                params: params.to_vec(),
            }),
        }
    }
}

/// What register 1 answers: `axis,type,arm_SN,controlbox_SN,vMAJ.MIN.REV`, NUL-padded to 40
/// bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VersionInfo {
    pub axis: u8,
    pub robot_type: u8,
    pub arm_sn: String,
    pub control_box_sn: String,
    pub major: u32,
    pub minor: u32,
    pub revision: u32,
}

impl VersionInfo {
    pub const PAYLOAD_LEN: usize = 40;

    /// The NUL-padded 40-byte payload.
    pub fn encode(&self) -> Vec<u8> {
        let text = format!(
            "{},{},{},{},v{}.{}.{}",
            self.axis,
            self.robot_type,
            self.arm_sn,
            self.control_box_sn,
            self.major,
            self.minor,
            self.revision
        );
        let mut out = text.into_bytes();
        // At least one NUL: the SDK cuts at the first one (and otherwise drops the last byte).
        out.truncate(Self::PAYLOAD_LEN - 1);
        out.resize(Self::PAYLOAD_LEN, 0);
        out
    }

    pub fn decode(payload: &[u8]) -> Result<Self, CodecError> {
        let end = payload
            .iter()
            .position(|b| *b == 0)
            .unwrap_or(payload.len());
        let text = String::from_utf8_lossy(&payload[..end]).into_owned();
        let bad = || CodecError::Version(text.clone());
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        let [axis, robot_type, arm_sn, control_box_sn, version] = fields.as_slice() else {
            return Err(bad());
        };
        let version = version.trim_start_matches(['v', 'V']);
        let numbers: Vec<u32> = version
            .split('.')
            .map(|n| n.trim().parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|_| bad())?;
        let [major, minor, revision] = numbers.as_slice() else {
            return Err(bad());
        };
        Ok(Self {
            axis: axis.parse().map_err(|_| bad())?,
            robot_type: robot_type.parse().map_err(|_| bad())?,
            arm_sn: arm_sn.to_string(),
            control_box_sn: control_box_sn.to_string(),
            major: *major,
            minor: *minor,
            revision: *revision,
        })
    }

    /// True when the firmware is at least `major.minor.revision`.
    pub fn at_least(&self, major: u32, minor: u32, revision: u32) -> bool {
        (self.major, self.minor, self.revision) >= (major, minor, revision)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn hex(text: &str) -> Vec<u8> {
        let digits: String = text.chars().filter(|c| c.is_ascii_hexdigit()).collect();
        (0..digits.len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&digits[i..i + 2], 16).unwrap_or(0))
            .collect()
    }

    #[test]
    fn golden_get_version_request() {
        let frame = Request::GetVersion.frame(1, ProtocolId::PRIVATE);
        assert_eq!(frame.encode(), hex("00 01 00 02 00 01 01"));
    }

    #[test]
    fn golden_set_mode_and_state() {
        let set_mode = Request::SetMode {
            mode: 0,
            detection: Some(0),
        };
        assert_eq!(
            set_mode.frame(3, ProtocolId::PRIVATE_KEEPALIVE).encode(),
            hex("00 03 00 03 00 03 13 00 00")
        );
        assert_eq!(
            Request::SetState(0)
                .frame(4, ProtocolId::PRIVATE_KEEPALIVE)
                .encode(),
            hex("00 04 00 03 00 02 0C 00")
        );
    }

    #[test]
    fn golden_replies() -> Result<(), CodecError> {
        let mut buf = hex("00 05 00 03 00 03 0D 00 02");
        let reply = ReplyFrame::take(&mut buf)?;
        assert!(buf.is_empty());
        assert_eq!(
            reply,
            Some(ReplyFrame {
                transaction: 5,
                protocol: ProtocolId::PRIVATE_KEEPALIVE,
                register: Register::GET_STATE,
                status: Status(0),
                payload: vec![2],
            })
        );
        let mut buf = hex("00 02 00 03 00 02 0B 10");
        let reply = ReplyFrame::take(&mut buf)?.map(|r| r.status);
        assert_eq!(reply.map(|s| s.not_ready()), Some(true));
        Ok(())
    }

    #[test]
    fn golden_move_joint() -> Result<(), CodecError> {
        let request = Request::MoveJoint {
            joints: [10f64.to_radians(), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            speed: 20f64.to_radians(),
            acceleration: 500f64.to_radians(),
            move_time: 0.0,
            only_check: None,
        };
        let expected = hex(
            "00 06 00 03 00 29 17 C2B8323E 00000000 00000000 00000000 00000000 00000000 00000000 C2B8B23E 58A00B41 00000000",
        );
        let bytes = request.frame(6, ProtocolId::PRIVATE_KEEPALIVE).encode();
        assert_eq!(bytes, expected);
        let mut buf = bytes;
        let frame = RequestFrame::take(&mut buf)?.ok_or(CodecError::Truncated)?;
        let decoded = Request::decode(frame.register, &frame.params)?;
        let Request::MoveJoint { joints, speed, .. } = decoded else {
            return Err(CodecError::Truncated);
        };
        assert!((joints[0] - 10f64.to_radians()).abs() < 1e-6);
        assert!((speed - 20f64.to_radians()).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn golden_move_line_common_form() -> Result<(), CodecError> {
        let request = Request::MoveLine {
            pose: CartesianPose {
                position: [0.3, 0.0, 0.3],
                rpy: [std::f64::consts::PI, 0.0, 0.0],
            },
            speed: 0.1,
            acceleration: 2.0,
            move_time: 0.0,
            options: Some(MoveLineOptions {
                radius: -0.001,
                coord: 0,
                axis_angle: false,
                only_check: 0,
                motion_type: None,
            }),
        };
        let expected = hex(
            "00 07 00 03 00 2C 15 00009643 00000000 00009643 DB0F4940 00000000 00000000 0000C842 0000FA44 00000000 000080BF 00 00 00",
        );
        let bytes = request.frame(7, ProtocolId::PRIVATE_KEEPALIVE).encode();
        assert_eq!(bytes, expected);
        let mut buf = bytes;
        let frame = RequestFrame::take(&mut buf)?.ok_or(CodecError::Truncated)?;
        assert_eq!(frame.params.len(), 43);
        let decoded = Request::decode(frame.register, &frame.params)?;
        assert!(matches!(decoded, Request::MoveLine { options: Some(o), .. } if o.radius < 0.0));
        Ok(())
    }

    #[test]
    fn golden_servo_cart() {
        let request = Request::ServoCart {
            pose: CartesianPose {
                position: [0.3, 0.0, 0.3],
                rpy: [std::f64::consts::PI, 0.0, 0.0],
            },
            speed: 0.0,
            acceleration: 0.0,
            tool_frame: false,
        };
        let expected = hex(
            "00 09 00 03 00 25 1E 00009643 00000000 00009643 DB0F4940 00000000 00000000 00000000 00000000 00000000",
        );
        assert_eq!(
            request.frame(9, ProtocolId::PRIVATE_KEEPALIVE).encode(),
            expected
        );
    }

    #[test]
    fn move_line_keeps_infinity_for_unspecified_coordinates() -> Result<(), CodecError> {
        let mut params = f32_bytes(&[f32::INFINITY, 0.0, 300.0, 3.0, 0.0, 0.0, 100.0, 2000.0, 0.0]);
        assert_eq!(params.len(), 36);
        let decoded = Request::decode(Register::MOVE_LINE, &params)?;
        let Request::MoveLine { pose, .. } = decoded else {
            return Err(CodecError::Truncated);
        };
        assert!(pose.position[0].is_infinite());
        params.push(0);
        assert!(Request::decode(Register::MOVE_LINE, &params).is_ok());
        params.truncate(30);
        assert!(matches!(
            Request::decode(Register::MOVE_LINE, &params),
            Err(CodecError::ParamSize { found: 30, .. })
        ));
        Ok(())
    }

    #[test]
    fn partial_frames_wait_and_heartbeats_split() -> Result<(), CodecError> {
        let full = Request::GetState.frame(9, ProtocolId::PRIVATE).encode();
        let mut buf = full[..4].to_vec();
        assert_eq!(RequestFrame::take(&mut buf)?, None);
        buf.extend_from_slice(&full[4..]);
        // The SDK's legacy heartbeat: protocol 1, register 0, one byte.
        buf.extend_from_slice(&hex("00 00 00 01 00 02 00 00"));
        let first = RequestFrame::take(&mut buf)?;
        assert_eq!(first.map(|f| f.register), Some(Register::GET_STATE));
        let heartbeat = RequestFrame::take(&mut buf)?;
        assert_eq!(heartbeat.map(|f| f.protocol), Some(ProtocolId::HEARTBEAT));
        assert!(buf.is_empty());
        Ok(())
    }

    #[test]
    fn version_string_round_trip() -> Result<(), CodecError> {
        let v = VersionInfo {
            axis: 6,
            robot_type: 6,
            arm_sn: "XI1202".into(),
            control_box_sn: "AC1302".into(),
            major: 2,
            minor: 6,
            revision: 0,
        };
        let payload = v.encode();
        assert_eq!(payload.len(), 40);
        assert!(payload.starts_with(b"6,6,XI1202,AC1302,v2.6.0\0"));
        assert_eq!(VersionInfo::decode(&payload)?, v);
        assert!(v.at_least(2, 0, 102) && !v.at_least(2, 6, 1));
        assert!(VersionInfo::decode(b"garbage\0").is_err());
        Ok(())
    }

    proptest! {
        #[test]
        fn decoders_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..200)) {
            let mut buf = bytes.clone();
            while let Ok(Some(frame)) = RequestFrame::take(&mut buf) {
                let _ = Request::decode(frame.register, &frame.params);
            }
            let mut buf = bytes.clone();
            while let Ok(Some(_)) = ReplyFrame::take(&mut buf) {}
            let _ = VersionInfo::decode(&bytes);
        }

        #[test]
        fn any_register_with_any_params_decodes_or_errors(register in any::<u8>(), params in prop::collection::vec(any::<u8>(), 0..64)) {
            match Request::decode(Register(register), &params) {
                Ok(request) => {
                    // Whatever decodes encodes back to a frame of the same register.
                    prop_assert_eq!(request.register(), Register(register));
                }
                Err(CodecError::ParamSize { register: r, found, .. }) => {
                    prop_assert_eq!(r, Register(register));
                    prop_assert_eq!(found, params.len());
                }
                Err(other) => prop_assert!(false, "unexpected {other}"),
            }
        }

        #[test]
        fn typed_requests_round_trip(q in prop::array::uniform7(-6.0f64..6.0), speed in 0.01f64..3.0) {
            let request = Request::ServoJ { joints: q, speed, acceleration: 10.0, move_time: 0.0 };
            let frame = request.frame(42, ProtocolId::PRIVATE_KEEPALIVE);
            let mut buf = frame.encode();
            let back = RequestFrame::take(&mut buf).ok().flatten().ok_or_else(|| TestCaseError::fail("no frame"))?;
            prop_assert_eq!(&back, &frame);
            let decoded = Request::decode(back.register, &back.params).map_err(|e| TestCaseError::fail(e.to_string()))?;
            let Request::ServoJ { joints, .. } = decoded else { return Err(TestCaseError::fail("not servoj")) };
            for (a, b) in joints.iter().zip(q.iter()) {
                prop_assert!((a - b).abs() < 1e-5);
            }
        }
    }
}
