//! The Allegro hand's CAN protocol (V4, with the V5 scaling as a profile): identifiers
//! `(message << 2) | device`, little-endian payloads, joint positions in encoder counts and
//! torques in PWM duty counts. Counts exist only here; the rest of the rig sees radians and
//! normalised torques (duty / the profile's full scale).

use retarget::robots::HandSide;

use crate::can::CanFrame;

/// Message ids (before the shift by 2).
pub mod msg {
    pub const SYSTEM_ON: u16 = 0x40;
    pub const SYSTEM_OFF: u16 = 0x41;
    /// + finger (0 index, 1 middle, 2 ring, 3 thumb).
    pub const SET_TORQUE: u16 = 0x60;
    pub const SET_PERIOD: u16 = 0x81;
    pub const CONFIG: u16 = 0x68;
    pub const HAND_INFO: u16 = 0x80;
    pub const SERIAL: u16 = 0x88;
    /// + finger.
    pub const FINGER_POSE: u16 = 0x20;
    pub const IMU: u16 = 0x30;
    /// + finger.
    pub const TEMPERATURE: u16 = 0x38;
}

/// The 11-bit identifier of a message for a device (0–3).
pub fn can_id(message: u16, device: u8) -> u16 {
    (message << 2) | u16::from(device & 0x03)
}

/// Status bits of HAND_INFO byte 6.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HandStatusBits(pub u8);

impl HandStatusBits {
    pub fn servo_on(self) -> bool {
        self.0 & 0x01 != 0
    }
    pub fn high_temperature(self) -> bool {
        self.0 & 0x02 != 0
    }
    pub fn internal_communication_fault(self) -> bool {
        self.0 & 0x04 != 0
    }
}

/// The HAND_INFO reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HandInfo {
    pub hardware_version: u16,
    pub firmware_version: u16,
    pub side: HandSide,
    /// °C.
    pub temperature: u8,
    pub status: HandStatusBits,
}

/// Scaling and limits of a hand generation, chosen from the hardware version.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandProfile {
    pub name: &'static str,
    /// Radians per encoder count.
    pub radians_per_count: f64,
    /// PWM counts of normalised torque 1.0.
    pub pwm_full_scale: f64,
    /// Largest |PWM| per joint, CAN order.
    pub pwm_limits: [i16; 16],
    /// Per-joint factor on the commanded PWM (V5 type B halves joints 1, 5 and 9).
    pub pwm_factors: [f64; 16],
}

const V4_FINGER_PWM: [i16; 4] = [375, 675, 450, 285];
const V4_THUMB_PWM: [i16; 4] = [525, 405, 270, 270];

impl HandProfile {
    /// Allegro V4: 333.3/65536 degrees per count, PWM = τ × 1200, the drivers' per-joint clamps.
    pub fn v4() -> Self {
        let mut pwm_limits = [0; 16];
        for f in 0..3 {
            pwm_limits[4 * f..4 * f + 4].copy_from_slice(&V4_FINGER_PWM);
        }
        pwm_limits[12..].copy_from_slice(&V4_THUMB_PWM);
        Self {
            name: "Allegro V4",
            radians_per_count: (333.3 / 65536.0f64).to_radians(),
            pwm_full_scale: 1200.0,
            pwm_limits,
            pwm_factors: [1.0; 16],
        }
    }

    /// Allegro V5: 0.088 degrees per count, raw = τ × 1430, clamped to ±240.
    pub fn v5() -> Self {
        Self {
            name: "Allegro V5",
            radians_per_count: 0.088f64.to_radians(),
            pwm_full_scale: 1430.0,
            pwm_limits: [240; 16],
            pwm_factors: [1.0; 16],
        }
    }

    /// The profile refined by the serial number: a V5 hand whose serial's fourth character is
    /// 'B' (type B) drives joints 1, 5 and 9 at half the PWM, as the official V5 driver does.
    pub fn with_serial(mut self, serial: &[u8; 8]) -> Self {
        if self.name == "Allegro V5" && serial[3] == b'B' {
            for j in [1, 5, 9] {
                self.pwm_factors[j] = 0.5;
            }
        }
        self
    }

    /// The profile of a hardware version (HAND_INFO bytes 0–1): its high byte is the generation.
    pub fn for_hardware(hardware_version: u16) -> Result<Self, AllegroCodecError> {
        match hardware_version >> 8 {
            4 => Ok(Self::v4()),
            5 => Ok(Self::v5()),
            _ => Err(AllegroCodecError::UnknownHardware { hardware_version }),
        }
    }

    pub fn counts_to_radians(&self, counts: i16) -> f64 {
        counts as f64 * self.radians_per_count
    }

    /// Normalised torque of a joint to PWM counts, clamped to the joint's limit.
    pub fn torque_to_pwm(&self, joint: usize, torque: f64) -> i16 {
        let limit = self.pwm_limits[joint] as f64;
        let pwm = (torque * self.pwm_full_scale * self.pwm_factors[joint]).clamp(-limit, limit);
        if pwm.is_finite() {
            pwm.round() as i16
        } else {
            0
        }
    }

    /// The normalised torque limit of a joint.
    pub fn torque_limit(&self, joint: usize) -> f64 {
        self.pwm_limits[joint] as f64 / self.pwm_full_scale
    }
}

/// Messages of the protocol, in device units.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AllegroMessage {
    SystemOn,
    SystemOff,
    /// PWM counts of joints 0–3 of a finger.
    SetTorque {
        finger: u8,
        pwm: [i16; 4],
    },
    /// Periods in ms of the position, IMU and temperature streams (0 disables one).
    SetPeriod {
        position_ms: u16,
        imu_ms: u16,
        temperature_ms: u16,
    },
    /// A remote request for a message id (HAND_INFO, SERIAL, FINGER_POSE + f, …). Encoded with
    /// DLC 0 (the vendor drivers' requests); decoded from a remote frame of any DLC.
    Request {
        message: u16,
    },
    HandInfo(HandInfo),
    /// Eight ASCII characters (the drivers print them after "SAH040").
    Serial([u8; 8]),
    /// Encoder counts of joints 0–3 of a finger.
    FingerPose {
        finger: u8,
        counts: [i16; 4],
    },
    /// °C of joints 0–3 of a finger.
    Temperature {
        finger: u8,
        celsius: [u8; 4],
    },
    /// Any other id, kept as it came.
    Other {
        message: u16,
        remote: bool,
        data: Vec<u8>,
    },
}

/// Decoding errors; decoders return these for any frame, never panic.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AllegroCodecError {
    #[error("Allegro frame {id:03X} ({name}): {found} data bytes, expected {expected}")]
    Length {
        id: u16,
        name: &'static str,
        expected: usize,
        found: usize,
    },
    #[error(
        "the Allegro hand reports hardware version 0x{hardware_version:04X}: only V4 (0x04xx) and V5 (0x05xx) are supported"
    )]
    UnknownHardware { hardware_version: u16 },
    #[error("Allegro HAND_INFO: hand type {0} is neither right (0) nor left (1)")]
    HandType(u8),
}

fn i16s(data: &[u8]) -> [i16; 4] {
    let mut out = [0; 4];
    for (o, c) in out.iter_mut().zip(data.chunks_exact(2)) {
        *o = i16::from_le_bytes([c[0], c[1]]);
    }
    out
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    // Every message here is at most 8 bytes with an 11-bit id.
    CanFrame::data_masked(id, data)
}

impl AllegroMessage {
    /// The frame for a device (0–3).
    pub fn encode(&self, device: u8) -> CanFrame {
        match self {
            AllegroMessage::SystemOn => frame(can_id(msg::SYSTEM_ON, device), &[]),
            AllegroMessage::SystemOff => frame(can_id(msg::SYSTEM_OFF, device), &[]),
            AllegroMessage::SetTorque { finger, pwm } => {
                let mut data = [0u8; 8];
                for (c, v) in data.chunks_exact_mut(2).zip(pwm) {
                    c.copy_from_slice(&v.to_le_bytes());
                }
                frame(
                    can_id(msg::SET_TORQUE + u16::from(finger & 3), device),
                    &data,
                )
            }
            AllegroMessage::SetPeriod {
                position_ms,
                imu_ms,
                temperature_ms,
            } => {
                let mut data = [0u8; 6];
                data[0..2].copy_from_slice(&position_ms.to_le_bytes());
                data[2..4].copy_from_slice(&imu_ms.to_le_bytes());
                data[4..6].copy_from_slice(&temperature_ms.to_le_bytes());
                frame(can_id(msg::SET_PERIOD, device), &data)
            }
            // DLC 0, as both vendor drivers send their requests (ROS 1 `canSentRTR`:
            // `CanMsg.LEN = 0`; ROS 2 `send_message(id)`: `can_dlc = 0`).
            AllegroMessage::Request { message } => {
                CanFrame::remote_masked(can_id(*message, device), 0)
            }
            AllegroMessage::HandInfo(info) => {
                let mut data = [0u8; 7];
                data[0..2].copy_from_slice(&info.hardware_version.to_le_bytes());
                data[2..4].copy_from_slice(&info.firmware_version.to_le_bytes());
                data[4] = match info.side {
                    HandSide::Right => 0,
                    HandSide::Left => 1,
                };
                data[5] = info.temperature;
                data[6] = info.status.0;
                frame(can_id(msg::HAND_INFO, device), &data)
            }
            AllegroMessage::Serial(chars) => frame(can_id(msg::SERIAL, device), chars),
            AllegroMessage::FingerPose { finger, counts } => {
                let mut data = [0u8; 8];
                for (c, v) in data.chunks_exact_mut(2).zip(counts) {
                    c.copy_from_slice(&v.to_le_bytes());
                }
                frame(
                    can_id(msg::FINGER_POSE + u16::from(finger & 3), device),
                    &data,
                )
            }
            AllegroMessage::Temperature { finger, celsius } => frame(
                can_id(msg::TEMPERATURE + u16::from(finger & 3), device),
                celsius,
            ),
            AllegroMessage::Other {
                message,
                remote,
                data,
            } => {
                if *remote {
                    CanFrame::remote_masked(can_id(*message, device), data.len())
                } else {
                    frame(can_id(*message, device), data)
                }
            }
        }
    }

    /// The device id and message of a frame. Remote frames of any id decode as
    /// [`AllegroMessage::Request`]; unknown ids as [`AllegroMessage::Other`].
    pub fn decode(frame: &CanFrame) -> Result<(u8, Self), AllegroCodecError> {
        let device = (frame.id() & 0x03) as u8;
        let message = frame.id() >> 2;
        if frame.is_remote() {
            return Ok((device, AllegroMessage::Request { message }));
        }
        let data = frame.payload();
        let need = |name: &'static str, expected: usize| {
            if data.len() >= expected {
                Ok(())
            } else {
                Err(AllegroCodecError::Length {
                    id: frame.id(),
                    name,
                    expected,
                    found: data.len(),
                })
            }
        };
        let decoded = match message {
            msg::SYSTEM_ON => AllegroMessage::SystemOn,
            msg::SYSTEM_OFF => AllegroMessage::SystemOff,
            m if (msg::SET_TORQUE..msg::SET_TORQUE + 4).contains(&m) => {
                need("SET_TORQUE", 8)?;
                AllegroMessage::SetTorque {
                    finger: (m - msg::SET_TORQUE) as u8,
                    pwm: i16s(data),
                }
            }
            msg::SET_PERIOD => {
                need("SET_PERIOD", 6)?;
                AllegroMessage::SetPeriod {
                    position_ms: u16::from_le_bytes([data[0], data[1]]),
                    imu_ms: u16::from_le_bytes([data[2], data[3]]),
                    temperature_ms: u16::from_le_bytes([data[4], data[5]]),
                }
            }
            msg::HAND_INFO => {
                need("HAND_INFO", 7)?;
                AllegroMessage::HandInfo(HandInfo {
                    hardware_version: u16::from_le_bytes([data[0], data[1]]),
                    firmware_version: u16::from_le_bytes([data[2], data[3]]),
                    side: match data[4] {
                        0 => HandSide::Right,
                        1 => HandSide::Left,
                        other => return Err(AllegroCodecError::HandType(other)),
                    },
                    temperature: data[5],
                    status: HandStatusBits(data[6]),
                })
            }
            msg::SERIAL => {
                need("SERIAL", 8)?;
                let mut chars = [0u8; 8];
                chars.copy_from_slice(&data[..8]);
                AllegroMessage::Serial(chars)
            }
            m if (msg::FINGER_POSE..msg::FINGER_POSE + 4).contains(&m) => {
                need("FINGER_POSE", 8)?;
                AllegroMessage::FingerPose {
                    finger: (m - msg::FINGER_POSE) as u8,
                    counts: i16s(data),
                }
            }
            m if (msg::TEMPERATURE..msg::TEMPERATURE + 4).contains(&m) => {
                need("TEMPERATURE", 4)?;
                AllegroMessage::Temperature {
                    finger: (m - msg::TEMPERATURE) as u8,
                    celsius: [data[0], data[1], data[2], data[3]],
                }
            }
            _ => AllegroMessage::Other {
                message,
                remote: false,
                data: data.to_vec(),
            },
        };
        Ok((device, decoded))
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn bytes(frame: &CanFrame) -> (u16, Vec<u8>) {
        (frame.id(), frame.payload().to_vec())
    }

    #[test]
    fn golden_frames() {
        assert_eq!(bytes(&AllegroMessage::SystemOn.encode(0)), (0x100, vec![]));
        assert_eq!(bytes(&AllegroMessage::SystemOff.encode(0)), (0x104, vec![]));
        // Thumb torques 100, −100, 300, −1 on device 1: id (0x63 << 2) | 1.
        let torque = AllegroMessage::SetTorque {
            finger: 3,
            pwm: [100, -100, 300, -1],
        };
        assert_eq!(
            bytes(&torque.encode(1)),
            (0x18D, vec![0x64, 0x00, 0x9C, 0xFF, 0x2C, 0x01, 0xFF, 0xFF])
        );
        let period = AllegroMessage::SetPeriod {
            position_ms: 3,
            imu_ms: 0,
            temperature_ms: 500,
        };
        assert_eq!(
            bytes(&period.encode(0)),
            (0x204, vec![0x03, 0x00, 0x00, 0x00, 0xF4, 0x01])
        );
        let info = AllegroMessage::Request {
            message: msg::HAND_INFO,
        }
        .encode(0);
        assert!(info.is_remote());
        assert_eq!((info.id(), info.len()), (0x200, 0));
        // Middle finger position frame, id 0x21 << 2 = 0x84.
        let pose = AllegroMessage::FingerPose {
            finger: 1,
            counts: [0, 8847, -1966, 32767],
        };
        assert_eq!(
            bytes(&pose.encode(0)),
            (0x084, vec![0x00, 0x00, 0x8F, 0x22, 0x52, 0xF8, 0xFF, 0x7F])
        );
    }

    #[test]
    fn requests_go_out_with_dlc_0_as_the_vendor_drivers_send_them() {
        let requests = [msg::HAND_INFO, msg::SERIAL, msg::IMU]
            .into_iter()
            .chain((0..4).map(|f| msg::FINGER_POSE + f))
            .chain((0..4).map(|f| msg::TEMPERATURE + f));
        for message in requests {
            for device in 0..4 {
                let frame = AllegroMessage::Request { message }.encode(device);
                assert!(frame.is_remote(), "{frame:?}");
                assert_eq!(frame.len(), 0, "request for 0x{message:02X}: {frame:?}");
                assert_eq!(frame.id(), can_id(message, device));
                assert_eq!(
                    AllegroMessage::decode(&frame),
                    Ok((device, AllegroMessage::Request { message }))
                );
            }
        }
        // Remote frames of another length still decode as requests (the emulator answers them).
        let seven = CanFrame::remote(0x200, 7).unwrap_or_else(|| panic!("valid"));
        assert_eq!(
            AllegroMessage::decode(&seven),
            Ok((
                0,
                AllegroMessage::Request {
                    message: msg::HAND_INFO
                }
            ))
        );
    }

    #[test]
    fn hand_info_selects_the_profile() -> Result<(), AllegroCodecError> {
        let frame = CanFrame::data(0x200, &[0x01, 0x04, 0x10, 0x00, 0x00, 31, 0x01])
            .unwrap_or_else(|| panic!("valid"));
        let (device, message) = AllegroMessage::decode(&frame)?;
        assert_eq!(device, 0);
        let AllegroMessage::HandInfo(info) = message else {
            panic!("not hand info: {message:?}");
        };
        assert_eq!(info.hardware_version, 0x0401);
        assert_eq!(info.side, HandSide::Right);
        assert!(info.status.servo_on() && !info.status.high_temperature());
        let profile = HandProfile::for_hardware(info.hardware_version)?;
        assert_eq!(profile.name, "Allegro V4");
        assert_eq!(HandProfile::for_hardware(0x0500)?.name, "Allegro V5");
        let err = HandProfile::for_hardware(0x0302)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some(
                "the Allegro hand reports hardware version 0x0302: only V4 (0x04xx) and V5 (0x05xx) are supported"
            )
        );
        Ok(())
    }

    #[test]
    fn scaling_follows_the_profiles() {
        let v4 = HandProfile::v4();
        // 8847 counts = 45.0°.
        assert!((v4.counts_to_radians(8847).to_degrees() - 44.99).abs() < 0.01);
        assert_eq!(v4.torque_to_pwm(1, 0.1), 120);
        // Clamped to the joint's limit: joint 3 of a finger at 285 counts.
        assert_eq!(v4.torque_to_pwm(3, 1.0), 285);
        assert_eq!(v4.torque_to_pwm(12, -1.0), -525);
        assert_eq!(v4.torque_to_pwm(0, f64::NAN), 0);
        let v5 = HandProfile::v5();
        assert_eq!(v5.torque_to_pwm(0, 1.0), 240);
        assert_eq!(v5.torque_to_pwm(1, 0.1), 143);
        let type_b = HandProfile::v5().with_serial(b"V5RBL001");
        assert_eq!(type_b.torque_to_pwm(1, 0.1), 72);
        assert_eq!(type_b.torque_to_pwm(2, 0.1), 143);
        assert_eq!(
            HandProfile::v4()
                .with_serial(b"SAHBxxxx")
                .torque_to_pwm(1, 0.1),
            120
        );
        assert!((v5.counts_to_radians(1000).to_degrees() - 88.0).abs() < 1e-9);
    }

    #[test]
    fn short_frames_are_typed_errors() {
        let frame = CanFrame::data(0x080, &[1, 2, 3]).unwrap_or_else(|| panic!("valid"));
        let err = AllegroMessage::decode(&frame).err().map(|e| e.to_string());
        assert_eq!(
            err.as_deref(),
            Some("Allegro frame 080 (FINGER_POSE): 3 data bytes, expected 8")
        );
    }

    proptest! {
        #[test]
        fn decoding_any_frame_never_panics(id in 0u16..0x800, data in prop::collection::vec(any::<u8>(), 0..=8), remote in any::<bool>()) {
            let frame = if remote { CanFrame::remote(id, data.len() as u8) } else { CanFrame::data(id, &data) };
            if let Some(frame) = frame {
                let _ = AllegroMessage::decode(&frame);
            }
        }

        #[test]
        fn messages_round_trip(finger in 0u8..4, counts in prop::array::uniform4(any::<i16>()), device in 0u8..4) {
            for message in [AllegroMessage::FingerPose { finger, counts }, AllegroMessage::SetTorque { finger, pwm: counts }] {
                let decoded = AllegroMessage::decode(&message.encode(device)).map_err(|e| TestCaseError::fail(e.to_string()))?;
                prop_assert_eq!(decoded, (device, message));
            }
        }
    }
}
