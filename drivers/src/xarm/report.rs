//! Report packets pushed by the controller: port 30001 (normal, 145 bytes, 5 Hz), 30002 (rich,
//! ≥ 245 bytes, 5 Hz) and 30003 (real-time, 87 bytes, or 135 with a force-torque sensor, 100 Hz).
//!
//! Every packet starts with its total length (u32 BE, counting itself); every later packet on a
//! connection has the same length. Integers are big-endian, floats little-endian; lengths are
//! millimetres on the wire and metres here.

use crate::xarm::CodecError;
use crate::xarm::codec::CartesianPose;
use crate::xarm::codes::{ControllerError, ControllerWarning};

/// Which report port a packet belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ReportKind {
    /// Port 30001.
    Normal,
    /// Port 30002 (what the Python SDK reads by default).
    Rich,
    /// Port 30003, the 100 Hz joint-state stream.
    RealTime,
}

impl ReportKind {
    pub fn name(self) -> &'static str {
        match self {
            ReportKind::Normal => "normal",
            ReportKind::Rich => "rich",
            ReportKind::RealTime => "real-time",
        }
    }

    /// The shortest packet of this kind that readers accept.
    pub fn min_len(self) -> usize {
        match self {
            ReportKind::Normal => NORMAL_LEN,
            ReportKind::Rich => RICH_MIN_LEN,
            ReportKind::RealTime => COMMON_LEN,
        }
    }
}

/// Bytes 0–86: length, state/mode, cmdnum, joints, pose, torques.
pub const COMMON_LEN: usize = 87;
/// The whole normal packet.
pub const NORMAL_LEN: usize = 145;
/// The shortest rich packet any firmware sends.
pub const RICH_MIN_LEN: usize = 245;
/// The rich packet this crate writes: a firmware length that ends after the counter.
pub const RICH_LEN: usize = 288;
/// The real-time packet with the force-torque fields.
pub const REAL_TIME_FT_LEN: usize = 135;

const MM_PER_M: f64 = 1000.0;

/// Fields every report carries.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReportCommon {
    /// 1 moving, 2 ready, 3 paused, 4 stopped, 5 system reset, 6 decelerating.
    pub state: u8,
    pub mode: u8,
    /// Queued commands.
    pub cmdnum: u16,
    /// rad; unused joints 0.
    pub joints: [f64; 7],
    /// The TCP (with the TCP offset applied) in the base frame.
    pub pose: CartesianPose,
    /// N·m (or A, if currents were selected with register 70).
    pub torques: [f64; 7],
}

impl ReportCommon {
    /// The first field that is not a finite number (NaN or ±∞), named, e.g. `joint 3 = NaN`:
    /// such a report says nothing about where the arm is and must not drive anything.
    pub fn first_non_finite(&self) -> Option<String> {
        let named = |what: &str, values: &[f64]| {
            values
                .iter()
                .position(|v| !v.is_finite())
                .map(|i| format!("{what} {} = {}", i + 1, values[i]))
        };
        named("joint", &self.joints)
            .or_else(|| named("TCP position axis", &self.pose.position))
            .or_else(|| named("TCP rotation angle", &self.pose.rpy))
            .or_else(|| named("joint torque", &self.torques))
    }
}

/// Bytes 87–144 of the normal and rich packets.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ReportNormal {
    /// Bit i = joint i + 1.
    pub brakes: u8,
    /// Bit i = joint i + 1.
    pub enabled: u8,
    pub error: ControllerError,
    pub warning: ControllerWarning,
    pub tcp_offset: CartesianPose,
    /// kg.
    pub payload_mass: f64,
    /// m, in the tool frame.
    pub payload_com: [f64; 3],
    /// 0–5.
    pub collision_sensitivity: u8,
    /// 0–5.
    pub teach_sensitivity: u8,
    pub gravity_direction: [f64; 3],
}

/// Bytes 145–287 of the rich packet.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReportRich {
    /// 6 for the xArm6.
    pub robot_type: u8,
    pub axis: u8,
    pub motor_tid: u8,
    pub motor_fid: u8,
    /// Up to 30 bytes of ASCII.
    pub firmware: String,
    /// TCP jerk (m/s³), min acc, max acc (m/s²), min speed, max speed (m/s).
    pub tcp_limits: [f64; 5],
    /// Joint jerk (rad/s³), min acc, max acc (rad/s²), min speed, max speed (rad/s).
    pub joint_limits: [f64; 5],
    /// Rotation jerk and max acceleration.
    pub rotation_limits: [f64; 2],
    /// Servo status / error, two bytes per joint.
    pub servo_codes: [u8; 14],
    pub tool_gpio: [u8; 2],
    /// °C.
    pub temperatures: [i8; 7],
    /// m/s.
    pub tcp_speed: f64,
    /// rad/s.
    pub joint_speeds: [f64; 7],
    pub counter: u32,
}

/// One report packet.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Report {
    pub common: ReportCommon,
    /// Present in normal and rich packets.
    pub normal: Option<ReportNormal>,
    /// Present in rich packets of 288 bytes or more.
    pub rich: Option<ReportRich>,
    /// Filtered and raw force-torque readings of a 135-byte real-time packet.
    pub force_torque: Option<[[f64; 6]; 2]>,
}

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u16(&mut self, v: u16) {
        self.0.extend_from_slice(&v.to_be_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_be_bytes());
    }
    fn f32s(&mut self, values: impl IntoIterator<Item = f64>) {
        for v in values {
            self.0.extend_from_slice(&(v as f32).to_le_bytes());
        }
    }
    fn pose(&mut self, pose: &CartesianPose) {
        self.f32s(pose.to_wire().map(f64::from));
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    // Callers check the packet length before reading, so these never index out of range.
    fn u8(&mut self) -> u8 {
        let v = self.bytes[self.at];
        self.at += 1;
        v
    }
    fn u16(&mut self) -> u16 {
        let v = u16::from_be_bytes([self.bytes[self.at], self.bytes[self.at + 1]]);
        self.at += 2;
        v
    }
    fn u32(&mut self) -> u32 {
        let b = &self.bytes[self.at..self.at + 4];
        self.at += 4;
        u32::from_be_bytes([b[0], b[1], b[2], b[3]])
    }
    fn f32(&mut self) -> f64 {
        let b = &self.bytes[self.at..self.at + 4];
        self.at += 4;
        f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64
    }
    fn f32s<const N: usize>(&mut self) -> [f64; N] {
        let mut out = [0.0; N];
        for o in &mut out {
            *o = self.f32();
        }
        out
    }
    fn pose(&mut self) -> CartesianPose {
        let v = self.f32s::<6>().map(|x| x as f32);
        CartesianPose::from_wire(&v)
    }
    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0; N];
        out.copy_from_slice(&self.bytes[self.at..self.at + N]);
        self.at += N;
        out
    }
}

impl Report {
    /// The packet for a port: normal 145 bytes, rich [`RICH_LEN`] bytes, real-time 87 bytes (135
    /// with force-torque readings). Missing optional parts are written as zeros.
    pub fn encode(&self, kind: ReportKind) -> Vec<u8> {
        let mut w = Writer(Vec::with_capacity(RICH_LEN));
        w.u32(0); // patched below
        let c = &self.common;
        w.u8((c.state & 0x0F) | (c.mode << 4));
        w.u16(c.cmdnum);
        w.f32s(c.joints);
        w.pose(&c.pose);
        w.f32s(c.torques);
        match kind {
            ReportKind::RealTime => {
                if let Some([filtered, raw]) = self.force_torque {
                    w.f32s(filtered);
                    w.f32s(raw);
                }
            }
            ReportKind::Normal | ReportKind::Rich => {
                let n = self.normal.unwrap_or_default();
                w.u8(n.brakes);
                w.u8(n.enabled);
                w.u8(n.error.0);
                w.u8(n.warning.0);
                w.pose(&n.tcp_offset);
                w.f32s([n.payload_mass]);
                w.f32s(n.payload_com.map(|v| v * MM_PER_M));
                w.u8(n.collision_sensitivity);
                w.u8(n.teach_sensitivity);
                w.f32s(n.gravity_direction);
                if kind == ReportKind::Rich {
                    let r = self.rich.clone().unwrap_or_default();
                    w.u8(r.robot_type);
                    w.u8(r.axis);
                    w.u8(0xAA);
                    w.u8(0x55);
                    w.u8(r.motor_tid);
                    w.u8(r.motor_fid);
                    let mut firmware = r.firmware.into_bytes();
                    firmware.resize(30, 0);
                    w.0.extend_from_slice(&firmware);
                    let [jerk, min_acc, max_acc, min_speed, max_speed] = r.tcp_limits;
                    w.f32s([jerk, min_acc, max_acc, min_speed, max_speed].map(|v| v * MM_PER_M));
                    w.f32s(r.joint_limits);
                    w.f32s(r.rotation_limits);
                    w.0.extend_from_slice(&r.servo_codes);
                    w.0.extend_from_slice(&r.tool_gpio);
                    w.0.extend(r.temperatures.map(|t| t as u8));
                    w.f32s([r.tcp_speed * MM_PER_M]);
                    w.f32s(r.joint_speeds);
                    w.u32(r.counter);
                }
            }
        }
        let len = w.0.len() as u32;
        w.0[..4].copy_from_slice(&len.to_be_bytes());
        w.0
    }

    /// Decodes one whole packet of a port, checking its length and the fields the SDK validates
    /// (state ≤ 9, mode ≤ 11, sensitivities 0–5). Fields a shorter firmware packet lacks are
    /// `None`.
    pub fn decode(packet: &[u8], kind: ReportKind) -> Result<Self, CodecError> {
        let too_short = || CodecError::ReportLength {
            kind: kind.name(),
            length: packet.len(),
            min: kind.min_len(),
        };
        if packet.len() < kind.min_len() {
            return Err(too_short());
        }
        let mut r = Reader {
            bytes: packet,
            at: 0,
        };
        let declared = r.u32() as usize;
        if declared != packet.len() {
            return Err(CodecError::ReportField {
                kind: kind.name(),
                field: "length",
                value: declared as i64,
            });
        }
        let state_mode = r.u8();
        let field = |field: &'static str, value: u8, max: u8| {
            if value > max {
                Err(CodecError::ReportField {
                    kind: kind.name(),
                    field,
                    value: value as i64,
                })
            } else {
                Ok(value)
            }
        };
        let common = ReportCommon {
            state: field("state", state_mode & 0x0F, 9)?,
            mode: field("mode", state_mode >> 4, 11)?,
            cmdnum: r.u16(),
            joints: r.f32s(),
            pose: r.pose(),
            torques: r.f32s(),
        };
        let mut report = Report {
            common,
            ..Default::default()
        };
        match kind {
            ReportKind::RealTime => {
                if packet.len() >= REAL_TIME_FT_LEN {
                    report.force_torque = Some([r.f32s(), r.f32s()]);
                }
            }
            ReportKind::Normal | ReportKind::Rich => {
                report.normal = Some(ReportNormal {
                    brakes: r.u8(),
                    enabled: r.u8(),
                    error: ControllerError(r.u8()),
                    warning: ControllerWarning(r.u8()),
                    tcp_offset: r.pose(),
                    payload_mass: r.f32(),
                    payload_com: r.f32s::<3>().map(|v| v / MM_PER_M),
                    collision_sensitivity: field("collision sensitivity", r.u8(), 5)?,
                    teach_sensitivity: field("teach sensitivity", r.u8(), 5)?,
                    gravity_direction: r.f32s(),
                });
                if kind == ReportKind::Rich && packet.len() >= RICH_LEN {
                    let robot_type = r.u8();
                    let axis = r.u8();
                    let _ids: [u8; 2] = r.bytes();
                    let motor_tid = r.u8();
                    let motor_fid = r.u8();
                    let firmware: [u8; 30] = r.bytes();
                    let end = firmware.iter().position(|b| *b == 0).unwrap_or(30);
                    report.rich = Some(ReportRich {
                        robot_type,
                        axis,
                        motor_tid,
                        motor_fid,
                        firmware: String::from_utf8_lossy(&firmware[..end]).into_owned(),
                        tcp_limits: r.f32s::<5>().map(|v| v / MM_PER_M),
                        joint_limits: r.f32s(),
                        rotation_limits: r.f32s(),
                        servo_codes: r.bytes(),
                        tool_gpio: r.bytes(),
                        temperatures: r.bytes::<7>().map(|b| b as i8),
                        tcp_speed: r.f32() / MM_PER_M,
                        joint_speeds: r.f32s(),
                        counter: r.u32(),
                    });
                }
            }
        }
        Ok(report)
    }
}

/// Splits a report byte stream into packets, as the SDK does: the first packet fixes the size,
/// and a later packet of another size is an error (the SDK closes the socket then).
#[derive(Debug)]
pub struct ReportStream {
    kind: ReportKind,
    buffer: Vec<u8>,
    size: Option<usize>,
}

impl ReportStream {
    pub fn new(kind: ReportKind) -> Self {
        Self {
            kind,
            buffer: Vec::new(),
            size: None,
        }
    }

    pub fn push(&mut self, bytes: &[u8]) {
        self.buffer.extend_from_slice(bytes);
    }

    /// The next whole packet, decoded; `Ok(None)` while more bytes are needed.
    pub fn next_report(&mut self) -> Result<Option<Report>, CodecError> {
        if self.buffer.len() < 4 {
            return Ok(None);
        }
        let len = u32::from_be_bytes([
            self.buffer[0],
            self.buffer[1],
            self.buffer[2],
            self.buffer[3],
        ]) as usize;
        if len < self.kind.min_len() || len > 4096 || self.size.is_some_and(|s| s != len) {
            return Err(CodecError::ReportLength {
                kind: self.kind.name(),
                length: len,
                min: self.size.unwrap_or(self.kind.min_len()),
            });
        }
        if self.buffer.len() < len {
            return Ok(None);
        }
        self.size = Some(len);
        let packet: Vec<u8> = self.buffer.drain(..len).collect();
        Report::decode(&packet, self.kind).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    #[test]
    fn non_finite_fields_are_named() {
        let mut c = sample().common;
        assert_eq!(c.first_non_finite(), None);
        c.joints[2] = f64::NAN;
        assert_eq!(c.first_non_finite().as_deref(), Some("joint 3 = NaN"));
        c.joints[2] = 0.0;
        c.pose.rpy[1] = f64::INFINITY;
        assert_eq!(
            c.first_non_finite().as_deref(),
            Some("TCP rotation angle 2 = inf")
        );
        c.pose.rpy[1] = 0.0;
        c.torques[5] = f64::NEG_INFINITY;
        assert_eq!(
            c.first_non_finite().as_deref(),
            Some("joint torque 6 = -inf")
        );
    }

    fn sample() -> Report {
        Report {
            common: ReportCommon {
                state: 2,
                mode: 1,
                cmdnum: 3,
                joints: [0.1, -0.2, -0.3, 0.0, 0.5, 0.6, 0.0],
                pose: CartesianPose {
                    position: [0.207, 0.0, 0.112],
                    rpy: [std::f64::consts::PI, 0.0, 0.0],
                },
                torques: [1.0, 2.0, 3.0, 0.5, 0.25, 0.125, 0.0],
            },
            normal: Some(ReportNormal {
                brakes: 0x3F,
                enabled: 0x3F,
                error: ControllerError(0),
                warning: ControllerWarning(0),
                tcp_offset: CartesianPose::default(),
                payload_mass: 0.8,
                payload_com: [0.0, 0.0, 0.05],
                collision_sensitivity: 3,
                teach_sensitivity: 3,
                gravity_direction: [0.0, 0.0, -1.0],
            }),
            rich: Some(ReportRich {
                robot_type: 6,
                axis: 6,
                firmware: "v2.6.0".into(),
                temperatures: [30, 31, 32, 33, 34, 35, 0],
                counter: 77,
                ..Default::default()
            }),
            force_torque: None,
        }
    }

    #[test]
    fn layouts_have_the_documented_sizes_and_offsets() {
        let r = sample();
        let normal = r.encode(ReportKind::Normal);
        assert_eq!(normal.len(), NORMAL_LEN);
        assert_eq!(&normal[..4], &145u32.to_be_bytes());
        assert_eq!(normal[4], 0x12, "state 2 | mode 1 << 4");
        assert_eq!(&normal[5..7], &[0, 3], "cmdnum BE");
        assert_eq!(&normal[7..11], &0.1f32.to_le_bytes(), "J1 LE");
        assert_eq!(&normal[35..39], &207.0f32.to_le_bytes(), "x in mm");
        assert_eq!(normal[87], 0x3F);
        assert_eq!(normal[88], 0x3F);
        assert_eq!(normal[131], 3, "collision sensitivity");
        assert_eq!(&normal[141..145], &(-1.0f32).to_le_bytes(), "gravity z");
        let rich = r.encode(ReportKind::Rich);
        assert_eq!(rich.len(), RICH_LEN);
        assert_eq!(rich[145], 6, "robot type");
        assert_eq!(rich[146], 6, "axis");
        assert_eq!(&rich[147..149], &[0xAA, 0x55]);
        assert_eq!(&rich[151..157], b"v2.6.0");
        assert_eq!(rich[245], 30, "J1 temperature");
        assert_eq!(&rich[284..288], &77u32.to_be_bytes());
        let real_time = r.encode(ReportKind::RealTime);
        assert_eq!(real_time.len(), COMMON_LEN);
    }

    #[test]
    fn packets_round_trip() -> Result<(), CodecError> {
        let r = sample();
        for kind in [ReportKind::Normal, ReportKind::Rich, ReportKind::RealTime] {
            let back = Report::decode(&r.encode(kind), kind)?;
            assert_eq!(back.common.state, 2);
            assert!((back.common.pose.position[0] - 0.207).abs() < 1e-7);
            assert_eq!(back.normal.is_some(), kind != ReportKind::RealTime);
            assert_eq!(back.rich.is_some(), kind == ReportKind::Rich);
        }
        let back = Report::decode(&r.encode(ReportKind::Rich), ReportKind::Rich)?;
        assert_eq!(back.rich.map(|x| x.firmware), Some("v2.6.0".to_string()));
        let mut with_ft = r.clone();
        with_ft.force_torque = Some([[1.0; 6], [2.0; 6]]);
        let bytes = with_ft.encode(ReportKind::RealTime);
        assert_eq!(bytes.len(), REAL_TIME_FT_LEN);
        assert_eq!(
            Report::decode(&bytes, ReportKind::RealTime)?.force_torque,
            Some([[1.0; 6], [2.0; 6]])
        );
        Ok(())
    }

    #[test]
    fn the_stream_splits_packets_and_refuses_a_size_change() -> Result<(), CodecError> {
        let r = sample();
        let packet = r.encode(ReportKind::Rich);
        let mut stream = ReportStream::new(ReportKind::Rich);
        stream.push(&packet[..100]);
        assert!(stream.next_report()?.is_none());
        stream.push(&packet[100..]);
        stream.push(&packet);
        assert!(stream.next_report()?.is_some());
        assert!(stream.next_report()?.is_some());
        assert!(stream.next_report()?.is_none());
        // A shorter packet after the first: the SDK's "report data error".
        let mut short = packet[..RICH_MIN_LEN].to_vec();
        short[..4].copy_from_slice(&(RICH_MIN_LEN as u32).to_be_bytes());
        stream.push(&short);
        assert!(matches!(
            stream.next_report(),
            Err(CodecError::ReportLength { .. })
        ));
        Ok(())
    }

    #[test]
    fn invalid_fields_are_refused() {
        let mut bytes = sample().encode(ReportKind::Normal);
        bytes[131] = 9;
        assert!(matches!(
            Report::decode(&bytes, ReportKind::Normal),
            Err(CodecError::ReportField {
                field: "collision sensitivity",
                value: 9,
                ..
            })
        ));
        let mut bytes = sample().encode(ReportKind::Normal);
        bytes[4] = 0xC2; // state 2, mode 12
        assert!(matches!(
            Report::decode(&bytes, ReportKind::Normal),
            Err(CodecError::ReportField { field: "mode", .. })
        ));
    }

    proptest! {
        #[test]
        fn decoding_arbitrary_bytes_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
            for kind in [ReportKind::Normal, ReportKind::Rich, ReportKind::RealTime] {
                let _ = Report::decode(&bytes, kind);
                let mut stream = ReportStream::new(kind);
                stream.push(&bytes);
                while let Ok(Some(_)) = stream.next_report() {}
            }
        }

        #[test]
        fn truncated_packets_are_typed_errors(cut in 0usize..RICH_LEN) {
            let bytes = sample().encode(ReportKind::Rich);
            let result = Report::decode(&bytes[..cut], ReportKind::Rich);
            prop_assert!(result.is_err());
        }
    }
}
