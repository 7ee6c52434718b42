//! Fuzzing of the device decoders on the stable toolchain (issue 22): proptest over arbitrary
//! bytes and, since random bytes rarely get past a magic or a length field, over valid
//! encodings mutated (truncated, bytes flipped or overwritten, bytes inserted or removed, length
//! fields set to extremes) and pushed in arbitrary chunks.
//!
//! Targets: the xArm command codec (request and reply frames, the typed requests, the version
//! string), the xArm report stream, the MVN datagram decoder and the sample reassembler, the
//! Allegro CAN frames, and the trigger box's line protocol. The pendant's datagrams are fuzzed
//! beside their decoder (`drivers::deadman`).
//!
//! The properties: a decoder never panics; a stream decoder makes progress on every packet it
//! returns and its output does not depend on how the bytes were split; nothing decoded is larger
//! than the bytes it came from; whatever decodes re-encodes to the same bytes or to a fixed
//! point (one more decode and encode changes nothing).
//!
//! Cases per target: `FUZZ_CASES` (a short run by default, for CI); `scripts/fuzz.sh` runs
//! long ones. No failure-persistence files are written: an input a run finds is kept as a named
//! regression test below.

use drivers::allegro::codec::{AllegroCodecError, AllegroMessage, HandInfo, HandStatusBits, msg};
use drivers::can::CanFrame;
use drivers::glove::codec::{
    Datagram, HEADER_LEN as MVN_HEADER_LEN, Header, POSE_ITEM_LEN, Reassembler, ScaleInfo,
    ScalePoint, ScaleSegment, SegmentPose,
};
use drivers::trigger::protocol::{self, BoxLine, Command};
use drivers::xarm::CodecError;
use drivers::xarm::codec::{
    CartesianPose, HEADER_LEN, MAX_FRAME_LEN, MoveLineOptions, ProtocolId, Register, ReplyFrame,
    Request, RequestFrame, Status, VersionInfo,
};
use drivers::xarm::report::{
    COMMON_LEN, NORMAL_LEN, REAL_TIME_FT_LEN, RICH_LEN, RICH_MIN_LEN, Report, ReportKind,
    ReportStream,
};
use proptest::prelude::*;
use proptest::sample::Index;
use retarget::robots::HandSide;

/// Cases per property: `FUZZ_CASES` when set, else `default` (sized for a short CI run).
/// (proptest's own `PROPTEST_CASES`, when set, overrides every property's count alike.)
fn config(default: u32) -> ProptestConfig {
    let cases = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default);
    ProptestConfig {
        cases,
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// As [`config`], for a property whose cases cost milliseconds (a pseudo-terminal each): a long
/// run's `FUZZ_CASES` divided by `divisor`, and never fewer than `default`.
fn config_scaled(default: u32, divisor: u32) -> ProptestConfig {
    let scaled = std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .map_or(default, |n| (n / divisor).max(default));
    ProptestConfig {
        cases: scaled,
        ..config(default)
    }
}

// ---------------------------------------------------------------------------------------------
// Mutations of valid encodings.

/// One edit of a byte string.
#[derive(Debug, Clone)]
enum Mutation {
    Truncate(Index),
    Flip(Index, u8),
    Set(Index, u8),
    Insert(Index, Vec<u8>),
    Remove(Index, usize),
    /// A 16-bit big-endian field (the xArm and MVN lengths) set to a value, often an extreme.
    U16(Index, u16),
    /// A 32-bit field (the xArm report length, MVN counters, MCAP lengths) set likewise.
    U32(Index, u32, bool),
}

fn extreme_u16() -> impl Strategy<Value = u16> {
    prop_oneof![
        Just(0),
        Just(1),
        Just(2),
        Just(0x7FFF),
        Just(0x8000),
        Just(u16::MAX),
        Just((MAX_FRAME_LEN - HEADER_LEN) as u16),
        Just((MAX_FRAME_LEN - HEADER_LEN + 1) as u16),
        any::<u16>(),
    ]
}

fn extreme_u32() -> impl Strategy<Value = u32> {
    prop_oneof![
        Just(0),
        Just(1),
        Just(4),
        Just(COMMON_LEN as u32),
        Just(NORMAL_LEN as u32),
        Just(RICH_MIN_LEN as u32),
        Just(4096),
        Just(4097),
        Just(0x7FFF_FFFF),
        Just(0x8000_0000),
        Just(u32::MAX),
        any::<u32>(),
    ]
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<Index>().prop_map(Mutation::Truncate),
        (any::<Index>(), 1u8..=255).prop_map(|(i, m)| Mutation::Flip(i, m)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<Index>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<Index>(), 1usize..16).prop_map(|(i, n)| Mutation::Remove(i, n)),
        (any::<Index>(), extreme_u16()).prop_map(|(i, v)| Mutation::U16(i, v)),
        (any::<Index>(), extreme_u32(), any::<bool>())
            .prop_map(|(i, v, be)| Mutation::U32(i, v, be)),
    ]
}

fn mutations() -> impl Strategy<Value = Vec<Mutation>> {
    prop::collection::vec(mutation(), 1..4)
}

fn apply(bytes: &mut Vec<u8>, mutations: &[Mutation]) {
    for m in mutations {
        let len = bytes.len();
        let at = |i: &Index| if len == 0 { 0 } else { i.index(len) };
        match m {
            Mutation::Truncate(i) => bytes.truncate(if len == 0 { 0 } else { i.index(len + 1) }),
            Mutation::Flip(i, mask) if len > 0 => bytes[at(i)] ^= mask,
            Mutation::Set(i, b) if len > 0 => bytes[at(i)] = *b,
            Mutation::Insert(i, b) => {
                let at = if len == 0 { 0 } else { i.index(len + 1) };
                bytes.splice(at..at, b.iter().copied());
            }
            Mutation::Remove(i, n) if len > 0 => {
                let at = at(i);
                bytes.drain(at..(at + n).min(len));
            }
            Mutation::U16(i, v) if len >= 2 => {
                let at = i.index(len - 1);
                bytes[at..at + 2].copy_from_slice(&v.to_be_bytes());
            }
            Mutation::U32(i, v, big_endian) if len >= 4 => {
                let at = i.index(len - 3);
                let b = if *big_endian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                };
                bytes[at..at + 4].copy_from_slice(&b);
            }
            _ => {}
        }
    }
}

/// Chunk sizes for pushing a byte string into a stream decoder (cycled; empty: one chunk).
fn chunk_sizes() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(1usize..80, 0..12)
}

fn chunks<'a>(bytes: &'a [u8], sizes: &[usize]) -> Vec<&'a [u8]> {
    if sizes.is_empty() {
        return vec![bytes];
    }
    let mut out = Vec::new();
    let mut at = 0;
    for size in sizes.iter().cycle() {
        if at >= bytes.len() {
            break;
        }
        let end = (at + size).min(bytes.len());
        out.push(&bytes[at..end]);
        at = end;
    }
    out
}

// ---------------------------------------------------------------------------------------------
// xArm command frames.

/// What a frame decoder gave for a byte stream: the frames, then the error that stopped it.
#[derive(Debug, PartialEq)]
struct Taken<F> {
    frames: Vec<F>,
    error: Option<CodecError>,
}

/// Takes every frame off `buffer`; each one must shorten it by at least a header.
fn take_all<F>(
    buffer: &mut Vec<u8>,
    out: &mut Taken<F>,
    take: fn(&mut Vec<u8>) -> Result<Option<F>, CodecError>,
) -> Result<(), TestCaseError> {
    while out.error.is_none() {
        let before = buffer.len();
        match take(buffer) {
            Ok(Some(frame)) => {
                prop_assert!(
                    buffer.len() + HEADER_LEN < before,
                    "a frame was taken without consuming its bytes ({before} -> {})",
                    buffer.len()
                );
                out.frames.push(frame);
            }
            Ok(None) => {
                prop_assert_eq!(buffer.len(), before, "an incomplete frame consumed bytes");
                break;
            }
            Err(e) => out.error = Some(e),
        }
    }
    Ok(())
}

/// The frames of a byte stream taken all at once and taken as its chunks arrive, which must agree.
fn frames_of<F: PartialEq + std::fmt::Debug>(
    bytes: &[u8],
    sizes: &[usize],
    take: fn(&mut Vec<u8>) -> Result<Option<F>, CodecError>,
) -> Result<Taken<F>, TestCaseError> {
    let mut whole = Taken {
        frames: Vec::new(),
        error: None,
    };
    take_all(&mut bytes.to_vec(), &mut whole, take)?;
    let mut split = Taken {
        frames: Vec::new(),
        error: None,
    };
    let mut buffer = Vec::new();
    for chunk in chunks(bytes, sizes) {
        if split.error.is_some() {
            break;
        }
        buffer.extend_from_slice(chunk);
        take_all(&mut buffer, &mut split, take)?;
    }
    prop_assert_eq!(
        &split,
        &whole,
        "the frames depend on how the stream was split"
    );
    Ok(whole)
}

/// A request decoded from a frame: its register is the frame's, an error names the register and
/// the size, and it re-encodes to parameters that decode to the same parameters again.
fn check_request(frame: &RequestFrame) -> Result<(), TestCaseError> {
    prop_assert!(frame.params.len() <= MAX_FRAME_LEN);
    match Request::decode(frame.register, &frame.params) {
        Ok(request) => {
            prop_assert_eq!(request.register(), frame.register);
            let params = request.params();
            let again = Request::decode(frame.register, &params)
                .map_err(|e| TestCaseError::fail(format!("{request:?} re-encoded: {e}")))?;
            prop_assert_eq!(again.params(), params, "{:?}", request);
            // The frame form of the request is what the frame carried (bar normalised fields).
            let reframed = again.frame(frame.transaction, frame.protocol);
            prop_assert_eq!(reframed.register, frame.register);
        }
        Err(CodecError::ParamSize {
            register, found, ..
        }) => {
            prop_assert_eq!(register, frame.register);
            prop_assert_eq!(found, frame.params.len());
        }
        Err(other) => prop_assert!(false, "unexpected error {other}"),
    }
    Ok(())
}

fn check_version(payload: &[u8]) -> Result<(), TestCaseError> {
    if let Ok(v) = VersionInfo::decode(payload) {
        let encoded = v.encode();
        prop_assert_eq!(encoded.len(), VersionInfo::PAYLOAD_LEN);
        // The payload keeps 39 bytes of text: a longer string is cut and cannot come back.
        let text = format!(
            "{},{},{},{},v{}.{}.{}",
            v.axis, v.robot_type, v.arm_sn, v.control_box_sn, v.major, v.minor, v.revision
        );
        if text.len() < VersionInfo::PAYLOAD_LEN {
            prop_assert_eq!(VersionInfo::decode(&encoded), Ok(v));
        }
    }
    Ok(())
}

fn f64_any() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -10.0f64..10.0,
        1 => any::<f64>(),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
    ]
}

fn pose() -> impl Strategy<Value = CartesianPose> {
    (
        prop::array::uniform3(f64_any()),
        prop::array::uniform3(f64_any()),
    )
        .prop_map(|(position, rpy)| CartesianPose { position, rpy })
}

/// The requests the driver sends, with any values (including non-finite ones).
fn request() -> impl Strategy<Value = Request> {
    prop_oneof![
        Just(Request::GetVersion),
        Just(Request::GetState),
        Just(Request::GetErrorWarn),
        Just(Request::CleanError),
        (any::<u8>(), any::<bool>())
            .prop_map(|(servo, enable)| Request::MotionEnable { servo, enable }),
        any::<u8>().prop_map(Request::SetState),
        (any::<u8>(), proptest::option::of(any::<u8>()))
            .prop_map(|(mode, detection)| Request::SetMode { mode, detection }),
        (
            pose(),
            f64_any(),
            f64_any(),
            f64_any(),
            proptest::option::of((
                f64_any(),
                any::<u8>(),
                any::<bool>(),
                any::<u8>(),
                proptest::option::of(any::<u8>())
            ))
        )
            .prop_map(|(pose, speed, acceleration, move_time, options)| {
                Request::MoveLine {
                    pose,
                    speed,
                    acceleration,
                    move_time,
                    options: options.map(|(radius, coord, axis_angle, only_check, motion_type)| {
                        MoveLineOptions {
                            radius,
                            coord,
                            axis_angle,
                            only_check,
                            motion_type,
                        }
                    }),
                }
            }),
        (
            prop::array::uniform7(f64_any()),
            f64_any(),
            f64_any(),
            f64_any(),
            proptest::option::of(any::<u8>())
        )
            .prop_map(|(joints, speed, acceleration, move_time, only_check)| {
                Request::MoveJoint {
                    joints,
                    speed,
                    acceleration,
                    move_time,
                    only_check,
                }
            }),
        (
            prop::array::uniform7(f64_any()),
            f64_any(),
            f64_any(),
            f64_any()
        )
            .prop_map(|(joints, speed, acceleration, move_time)| Request::ServoJ {
                joints,
                speed,
                acceleration,
                move_time,
            }),
        (pose(), f64_any(), f64_any(), any::<bool>()).prop_map(
            |(pose, speed, acceleration, tool_frame)| Request::ServoCart {
                pose,
                speed,
                acceleration,
                tool_frame,
            }
        ),
        pose().prop_map(Request::SetTcpOffset),
        any::<u8>().prop_map(Request::SetCollisionSensitivity),
        proptest::option::of(any::<u8>()).prop_map(|num| Request::GetJointPos { num }),
        any::<u8>().prop_map(Request::SetFeedbackType),
        (any::<u8>(), prop::collection::vec(any::<u8>(), 0..48)).prop_map(|(r, params)| {
            Request::Other {
                register: Register(r),
                params,
            }
        }),
    ]
}

fn protocol_id() -> impl Strategy<Value = ProtocolId> {
    prop_oneof![
        Just(ProtocolId::PRIVATE),
        Just(ProtocolId::PRIVATE_KEEPALIVE),
        Just(ProtocolId::HEARTBEAT),
        any::<u16>().prop_map(ProtocolId),
    ]
}

/// A stream of one to four request frames.
fn request_stream() -> impl Strategy<Value = Vec<u8>> {
    prop::collection::vec((request(), any::<u16>(), protocol_id()), 1..5).prop_map(|requests| {
        requests
            .into_iter()
            .flat_map(|(r, t, p)| r.frame(t, p).encode())
            .collect()
    })
}

fn reply_frame() -> impl Strategy<Value = ReplyFrame> {
    let version = (
        any::<u8>(),
        any::<u8>(),
        "[A-Za-z0-9]{0,12}",
        "[A-Za-z0-9]{0,12}",
        0u32..100,
        0u32..100,
        0u32..1000,
    )
        .prop_map(
            |(axis, robot_type, arm_sn, control_box_sn, major, minor, revision)| {
                VersionInfo {
                    axis,
                    robot_type,
                    arm_sn,
                    control_box_sn,
                    major,
                    minor,
                    revision,
                }
                .encode()
            },
        );
    let payload = prop_oneof![prop::collection::vec(any::<u8>(), 0..64), version];
    (
        any::<u16>(),
        protocol_id(),
        any::<u8>(),
        any::<u8>(),
        payload,
    )
        .prop_map(
            |(transaction, protocol, register, status, payload)| ReplyFrame {
                transaction,
                protocol,
                register: Register(register),
                status: Status(status),
                payload,
            },
        )
}

proptest! {
    #![proptest_config(config(512))]

    #[test]
    fn xarm_frames_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600), sizes in chunk_sizes()) {
        for frame in frames_of(&bytes, &sizes, RequestFrame::take)?.frames {
            check_request(&frame)?;
        }
        for frame in frames_of(&bytes, &sizes, ReplyFrame::take)?.frames {
            check_version(&frame.payload)?;
        }
    }

    /// A header with a plausible length and a known register, the rest arbitrary.
    #[test]
    fn xarm_requests_of_known_registers(
        register in prop_oneof![Just(Register::MOVE_LINE), Just(Register::MOVE_JOINT), Just(Register::MOVE_SERVOJ),
            Just(Register::MOVE_SERVO_CART), Just(Register::SET_TCP_OFFSET), Just(Register::SET_MODE),
            Just(Register::MOTION_EN), Just(Register::GET_JOINT_POS), any::<u8>().prop_map(Register)],
        params in prop::collection::vec(any::<u8>(), 0..64),
    ) {
        check_request(&RequestFrame { transaction: 1, protocol: ProtocolId::PRIVATE, register, params })?;
    }

    #[test]
    fn xarm_valid_requests_round_trip_and_survive_mutation(
        bytes in request_stream(), edits in mutations(), sizes in chunk_sizes(),
    ) {
        let clean = frames_of(&bytes, &sizes, RequestFrame::take)?;
        prop_assert_eq!(clean.error, None);
        let mut again = Vec::new();
        for frame in &clean.frames {
            check_request(frame)?;
            again.extend(frame.encode());
        }
        prop_assert_eq!(&again, &bytes, "frames re-encode to the bytes they came from");
        let mut mutated = bytes.clone();
        apply(&mut mutated, &edits);
        for frame in frames_of(&mutated, &sizes, RequestFrame::take)?.frames {
            check_request(&frame)?;
        }
    }

    #[test]
    fn xarm_valid_replies_round_trip_and_survive_mutation(
        replies in prop::collection::vec(reply_frame(), 1..4), edits in mutations(), sizes in chunk_sizes(),
    ) {
        let bytes: Vec<u8> = replies.iter().flat_map(ReplyFrame::encode).collect();
        let clean = frames_of(&bytes, &sizes, ReplyFrame::take)?;
        prop_assert_eq!(&clean.frames, &replies);
        prop_assert_eq!(clean.error, None);
        for frame in &clean.frames {
            check_version(&frame.payload)?;
        }
        let mut mutated = bytes;
        apply(&mut mutated, &edits);
        for frame in frames_of(&mutated, &sizes, ReplyFrame::take)?.frames {
            check_version(&frame.payload)?;
        }
    }

    #[test]
    fn xarm_version_strings(payload in prop_oneof![
        prop::collection::vec(any::<u8>(), 0..48),
        "[0-9 ,vV.+-]{0,40}".prop_map(String::into_bytes),
        ("[0-9]{1,4}", "[0-9]{1,4}", "[ -~]{0,10}", "[ -~]{0,10}", "[0-9.]{0,12}")
            .prop_map(|(a, t, s, b, v)| format!("{a},{t},{s},{b},v{v}").into_bytes()),
    ]) {
        check_version(&payload)?;
    }
}

// ---------------------------------------------------------------------------------------------
// xArm reports.

const KINDS: [ReportKind; 3] = [ReportKind::Normal, ReportKind::Rich, ReportKind::RealTime];

/// What a report stream gave: each report re-encoded (NaN-safe to compare), then the error.
fn reports_of(
    kind: ReportKind,
    bytes: &[u8],
    sizes: &[usize],
) -> Result<(Vec<Vec<u8>>, Option<String>), TestCaseError> {
    let run = |pieces: Vec<&[u8]>| -> Result<(Vec<Vec<u8>>, Option<String>), TestCaseError> {
        let mut stream = ReportStream::new(kind);
        let mut out = Vec::new();
        for piece in pieces {
            stream.push(piece);
            // Each report consumes at least its kind's minimum: bounded by the bytes pushed.
            for _ in 0..=bytes.len() / kind.min_len() {
                match stream.next_report() {
                    Ok(Some(report)) => {
                        out.push(check_report(&report, kind)?);
                    }
                    Ok(None) => break,
                    Err(e) => return Ok((out, Some(e.to_string()))),
                }
            }
        }
        // Nothing more can come out than the whole packets pushed.
        prop_assert!(out.len() <= bytes.len() / kind.min_len());
        Ok((out, None))
    };
    let whole = run(vec![bytes])?;
    let split = run(chunks(bytes, sizes))?;
    prop_assert_eq!(
        &split,
        &whole,
        "the reports depend on how the stream was split"
    );
    Ok(whole)
}

/// The rich packet's firmware string (30 bytes from offset 151).
const FIRMWARE: std::ops::Range<usize> = 151..181;

/// A decoded report re-encodes to a packet that decodes and re-encodes to itself.
///
/// Bar the rich packet's firmware string: it decodes lossily (a byte that is not UTF-8 becomes
/// U+FFFD, three bytes) and the encoder cuts it to 30 bytes, possibly inside a character, so it
/// is no fixed point (found by this fuzzing; cosmetic, reported).
fn check_report(report: &Report, kind: ReportKind) -> Result<Vec<u8>, TestCaseError> {
    let mask = |mut bytes: Vec<u8>| {
        if kind == ReportKind::Rich {
            bytes[FIRMWARE].fill(0);
        }
        bytes
    };
    let encoded = mask(report.encode(kind));
    let back = Report::decode(&encoded, kind)
        .map_err(|e| TestCaseError::fail(format!("{kind:?} report re-encoded: {e}")))?;
    prop_assert_eq!(mask(back.encode(kind)), encoded.clone());
    Ok(encoded)
}

/// A packet of a kind's length with valid state, mode and sensitivities, the rest arbitrary.
fn report_packet(kind: ReportKind) -> impl Strategy<Value = Vec<u8>> {
    let lengths: Vec<usize> = match kind {
        ReportKind::Normal => vec![NORMAL_LEN, NORMAL_LEN + 7],
        ReportKind::Rich => vec![RICH_MIN_LEN, RICH_LEN - 1, RICH_LEN, RICH_LEN + 40],
        ReportKind::RealTime => vec![COMMON_LEN, REAL_TIME_FT_LEN - 1, REAL_TIME_FT_LEN],
    };
    prop::sample::select(lengths)
        .prop_flat_map(|len| prop::collection::vec(any::<u8>(), len))
        .prop_map(move |mut p| {
            let len = p.len() as u32;
            p[..4].copy_from_slice(&len.to_be_bytes());
            p[4] = ((p[4] & 0x0F) % 10) | (((p[4] >> 4) % 12) << 4);
            if kind != ReportKind::RealTime {
                p[131] %= 6;
                p[132] %= 6;
            }
            p
        })
}

/// A packet from the encoder: the sample values of a controller, joints and pose from the strategy.
fn encoded_report(kind: ReportKind) -> impl Strategy<Value = Vec<u8>> {
    (
        0u8..10,
        0u8..12,
        prop::array::uniform7(f64_any()),
        pose(),
        any::<bool>(),
    )
        .prop_map(move |(state, mode, joints, pose, ft)| {
            let mut report = Report::default();
            report.common.state = state;
            report.common.mode = mode;
            report.common.joints = joints;
            report.common.pose = pose;
            if ft {
                report.force_torque = Some([[1.0; 6], [-1.0; 6]]);
            }
            if kind != ReportKind::RealTime {
                report.normal = Some(Default::default());
            }
            if kind == ReportKind::Rich {
                report.rich = Some(Default::default());
            }
            report.encode(kind)
        })
}

fn report_case(kind: ReportKind) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![report_packet(kind), encoded_report(kind)]
}

proptest! {
    #![proptest_config(config(256))]

    #[test]
    fn xarm_reports_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..700), sizes in chunk_sizes()) {
        for kind in KINDS {
            if let Ok(report) = Report::decode(&bytes, kind) {
                check_report(&report, kind)?;
            }
            reports_of(kind, &bytes, &sizes)?;
        }
    }

    /// Arbitrary bytes behind a length prefix the stream accepts, so that the decoder runs.
    #[test]
    fn xarm_reports_behind_a_valid_length(
        kind in prop::sample::select(KINDS.to_vec()),
        body in prop::collection::vec(any::<u8>(), 0..400),
        sizes in chunk_sizes(),
    ) {
        let len = (body.len() + 4).max(kind.min_len());
        let mut bytes = (len as u32).to_be_bytes().to_vec();
        bytes.extend(&body);
        reports_of(kind, &bytes, &sizes)?;
    }

    #[test]
    fn xarm_valid_reports_survive_mutation(
        (kind, packets) in prop::sample::select(KINDS.to_vec())
            .prop_flat_map(|kind| (Just(kind), prop::collection::vec(report_case(kind), 1..4))),
        edits in mutations(),
        sizes in chunk_sizes(),
    ) {
        // A stream keeps the size of its first packet: repeat the first packet's size.
        let size = packets[0].len();
        let packets: Vec<Vec<u8>> = packets.into_iter().filter(|p| p.len() == size).collect();
        let bytes: Vec<u8> = packets.concat();
        let (reports, error) = reports_of(kind, &bytes, &sizes)?;
        if error.is_none() {
            prop_assert_eq!(reports.len(), packets.len());
        }
        let mut mutated = bytes;
        apply(&mut mutated, &edits);
        reports_of(kind, &mutated, &sizes)?;
        for kind in KINDS {
            let _ = Report::decode(&mutated, kind);
        }
    }

    #[test]
    fn xarm_truncated_reports_are_refused(kind in prop::sample::select(KINDS.to_vec()), cut in any::<Index>()) {
        let full = Report::default().encode(kind);
        let at = cut.index(full.len());
        prop_assert!(Report::decode(&full[..at], kind).is_err());
        let mut stream = ReportStream::new(kind);
        stream.push(&full[..at]);
        prop_assert!(matches!(stream.next_report(), Ok(None) | Err(_)));
        prop_assert!(!matches!(stream.next_report(), Ok(Some(_))));
    }
}

// ---------------------------------------------------------------------------------------------
// MVN datagrams.

/// A decoded datagram re-encodes to the bytes it came from (its header's two reserved bytes
/// aside), and decodes to no more than its bytes can hold.
fn check_datagram(bytes: &[u8]) -> Result<(), TestCaseError> {
    let Ok(datagram) = Datagram::decode(bytes) else {
        return Ok(());
    };
    let header = match &datagram {
        Datagram::Pose { header, .. }
        | Datagram::Scale { header, .. }
        | Datagram::Skipped { header } => *header,
    };
    let end = MVN_HEADER_LEN + header.payload_size as usize;
    prop_assert!(end <= bytes.len());
    let mut original = bytes[..end].to_vec();
    original[20..22].fill(0);
    let mut encoded = Vec::new();
    header.encode(&mut encoded);
    prop_assert_eq!(
        &encoded[..],
        &original[..MVN_HEADER_LEN],
        "the header re-encodes"
    );
    match datagram {
        Datagram::Pose { items, .. } => {
            prop_assert_eq!(items.len(), header.item_count as usize);
            for item in &items {
                item.encode(&mut encoded);
            }
            prop_assert_eq!(encoded, original, "the pose items re-encode");
        }
        Datagram::Scale { info, .. } => {
            // Each segment takes at least 16 bytes and each point 24: no count allocates more.
            let payload = &original[MVN_HEADER_LEN..];
            prop_assert!(16 * info.segments.len() + 24 * info.points.len() + 8 <= payload.len());
            let mut again = Vec::new();
            info.encode(&mut again);
            prop_assert!(
                payload.starts_with(&again),
                "the scale information re-encodes"
            );
        }
        Datagram::Skipped { .. } => {}
    }
    Ok(())
}

fn f32_any() -> impl Strategy<Value = f32> {
    prop_oneof![
        4 => -2.0f32..2.0,
        1 => any::<f32>(),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
    ]
}

fn segment_pose() -> impl Strategy<Value = SegmentPose> {
    (
        prop_oneof![1i32..70, any::<i32>()],
        prop::array::uniform3(f32_any()),
        prop::array::uniform4(f32_any()),
    )
        .prop_map(|(segment_id, position, quaternion)| SegmentPose {
            segment_id,
            position,
            quaternion,
        })
}

fn mvn_header() -> impl Strategy<Value = Header> {
    (
        prop_oneof![Just(2u8), Just(13u8), 0u8..100],
        any::<u32>(),
        any::<u32>(),
        any::<u8>(),
    )
        .prop_map(
            |(message_type, sample_counter, time_code_ms, character_id)| Header {
                message_type,
                sample_counter,
                datagram_index: 0,
                last_datagram: true,
                item_count: 0,
                time_code_ms,
                character_id,
                body_segments: 23,
                props: 0,
                finger_segments: 40,
                payload_size: 0,
            },
        )
}

fn scale_info() -> impl Strategy<Value = ScaleInfo> {
    let segment = ("[a-zA-Z ]{0,12}", prop::array::uniform3(f32_any()))
        .prop_map(|(name, origin)| ScaleSegment { name, origin });
    let point = (
        any::<u16>(),
        any::<u16>(),
        "\\PC{0,8}",
        any::<u32>(),
        prop::array::uniform3(f32_any()),
    )
        .prop_map(|(segment_id, point_id, name, flags, offset)| ScalePoint {
            segment_id,
            point_id,
            name,
            flags,
            offset,
        });
    (
        prop::collection::vec(segment, 0..6),
        prop::collection::vec(point, 0..6),
    )
        .prop_map(|(segments, points)| ScaleInfo { segments, points })
}

/// The datagrams of a pose sample or a scale datagram, as the MVN streamer writes them.
fn mvn_datagrams() -> impl Strategy<Value = Vec<Vec<u8>>> {
    prop_oneof![
        (
            mvn_header(),
            prop::collection::vec(segment_pose(), 0..70),
            prop_oneof![Just(1500usize), 24usize..400]
        )
            .prop_map(|(h, items, max)| Datagram::encode_pose_sample(h, &items, max)),
        (mvn_header(), scale_info()).prop_map(|(h, info)| vec![Datagram::encode_scale(h, &info)]),
    ]
}

proptest! {
    #![proptest_config(config(512))]

    #[test]
    fn mvn_datagrams_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        check_datagram(&bytes)?;
    }

    /// Past the magic: a valid-looking header over arbitrary bytes, so that the payload decoders run.
    #[test]
    fn mvn_datagrams_behind_a_valid_magic(
        message_type in prop_oneof![Just(2u8), Just(13u8), 0u8..100],
        rest in prop::collection::vec(any::<u8>(), 0..500),
        fit_payload_size in any::<bool>(),
    ) {
        let mut bytes = format!("MXTP{message_type:02}").into_bytes();
        bytes.extend(&rest);
        if fit_payload_size && bytes.len() >= MVN_HEADER_LEN {
            let size = (bytes.len() - MVN_HEADER_LEN).min(u16::MAX as usize) as u16;
            bytes[22..24].copy_from_slice(&size.to_be_bytes());
            if message_type == 2 {
                bytes[11] = (size as usize / POSE_ITEM_LEN).min(255) as u8;
            }
        }
        check_datagram(&bytes)?;
    }

    #[test]
    fn mvn_valid_datagrams_round_trip_and_survive_mutation(datagrams in mvn_datagrams(), edits in mutations()) {
        for bytes in &datagrams {
            prop_assert!(Datagram::decode(bytes).is_ok() || bytes.len() > MVN_HEADER_LEN + u16::MAX as usize
                || has_non_finite(bytes), "a valid datagram was refused");
            check_datagram(bytes)?;
            let mut mutated = bytes.clone();
            apply(&mut mutated, &edits);
            check_datagram(&mutated)?;
        }
    }

    /// Arbitrary pose datagrams for a few sample counters, in any order: the reassembler never
    /// panics and never gives out more items than were pushed for a sample.
    #[test]
    fn mvn_reassembler_on_arbitrary_datagrams(
        pushes in prop::collection::vec((0u32..6, prop_oneof![0u8..4, any::<u8>().prop_map(|i| i & 0x7F)], any::<bool>(), 0usize..4), 0..200),
    ) {
        let mut reassembler = Reassembler::default();
        let mut pushed = std::collections::BTreeMap::<u32, usize>::new();
        for (counter, index, last, items) in pushes {
            let header = Header {
                message_type: 2,
                sample_counter: counter,
                datagram_index: index,
                last_datagram: last,
                item_count: items as u8,
                time_code_ms: 0,
                character_id: 0,
                body_segments: 23,
                props: 0,
                finger_segments: 40,
                payload_size: (items * POSE_ITEM_LEN) as u16,
            };
            let poses = vec![SegmentPose { segment_id: i32::from(index), position: [0.0; 3], quaternion: [1.0, 0.0, 0.0, 0.0] }; items];
            *pushed.entry(counter).or_default() += items;
            if let Some(sample) = reassembler.push(header, poses) {
                prop_assert_eq!(sample.header.sample_counter, counter);
                let total = pushed.remove(&counter).unwrap_or(0);
                prop_assert!(sample.items.len() <= total);
                prop_assert_eq!(sample.header.item_count as usize, sample.items.len().min(255));
            }
        }
    }

    /// The datagrams of one sample, in any order: it completes once, with every item in order.
    #[test]
    fn mvn_reassembler_joins_a_shuffled_sample(
        items in prop::collection::vec(segment_pose(), 1..70).prop_map(|v| v.into_iter().map(finite).collect::<Vec<_>>()),
        max in 24usize + 32..400,
        order in any::<u64>(),
    ) {
        let mut datagrams = Datagram::encode_pose_sample(
            Header { message_type: 2, sample_counter: 9, datagram_index: 0, last_datagram: true, item_count: 0,
                time_code_ms: 5, character_id: 0, body_segments: 23, props: 0, finger_segments: 40, payload_size: 0 },
            &items, max);
        // A deterministic shuffle from the case's seed.
        let mut state = order | 1;
        for i in (1..datagrams.len()).rev() {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            datagrams.swap(i, (state % (i as u64 + 1)) as usize);
        }
        let mut reassembler = Reassembler::default();
        let n = datagrams.len();
        for (k, bytes) in datagrams.iter().enumerate() {
            let Ok(Datagram::Pose { header, items: part }) = Datagram::decode(bytes) else {
                return Err(TestCaseError::fail("a pose datagram did not decode"));
            };
            let out = reassembler.push(header, part);
            if k + 1 < n {
                prop_assert!(out.is_none(), "completed before its last datagram");
            } else {
                let sample = out.ok_or_else(|| TestCaseError::fail("never completed"))?;
                prop_assert_eq!(&sample.items, &items);
                prop_assert_eq!(sample.header.time_code_ms, 5);
            }
        }
    }
}

fn finite(mut pose: SegmentPose) -> SegmentPose {
    for v in pose.position.iter_mut().chain(pose.quaternion.iter_mut()) {
        if !v.is_finite() {
            *v = 0.5;
        }
    }
    pose
}

/// Whether a pose datagram carries a non-finite value (a decoder may refuse those).
fn has_non_finite(bytes: &[u8]) -> bool {
    bytes.get(MVN_HEADER_LEN..).is_some_and(|payload| {
        payload
            .chunks_exact(4)
            .any(|b| !f32::from_be_bytes([b[0], b[1], b[2], b[3]]).is_finite())
    })
}

// ---------------------------------------------------------------------------------------------
// Allegro CAN frames.

fn check_can_frame(frame: &CanFrame) -> Result<(), TestCaseError> {
    match AllegroMessage::decode(frame) {
        Ok((device, message)) => {
            prop_assert_eq!(device, (frame.id() & 3) as u8);
            // Whatever decodes is a message this codec writes the same way again.
            let again = AllegroMessage::decode(&message.encode(device))
                .map_err(|e| TestCaseError::fail(format!("{message:?} re-encoded: {e}")))?;
            prop_assert_eq!(again, (device, message));
        }
        Err(AllegroCodecError::Length {
            id,
            found,
            expected,
            ..
        }) => {
            prop_assert_eq!(id, frame.id());
            prop_assert_eq!(found, frame.len());
            prop_assert!(found < expected);
        }
        Err(AllegroCodecError::HandType(t)) => prop_assert!(t > 1),
        Err(other) => prop_assert!(false, "unexpected error {other}"),
    }
    Ok(())
}

fn allegro_message() -> impl Strategy<Value = AllegroMessage> {
    prop_oneof![
        Just(AllegroMessage::SystemOn),
        Just(AllegroMessage::SystemOff),
        (0u8..4, prop::array::uniform4(any::<i16>()))
            .prop_map(|(finger, pwm)| AllegroMessage::SetTorque { finger, pwm }),
        (any::<u16>(), any::<u16>(), any::<u16>()).prop_map(|(p, i, t)| {
            AllegroMessage::SetPeriod {
                position_ms: p,
                imu_ms: i,
                temperature_ms: t,
            }
        }),
        (0u16..0x200).prop_map(|message| AllegroMessage::Request { message }),
        (
            any::<u16>(),
            any::<u16>(),
            any::<bool>(),
            any::<u8>(),
            any::<u8>()
        )
            .prop_map(
                |(hardware_version, firmware_version, left, temperature, status)| {
                    AllegroMessage::HandInfo(HandInfo {
                        hardware_version,
                        firmware_version,
                        side: if left {
                            HandSide::Left
                        } else {
                            HandSide::Right
                        },
                        temperature,
                        status: HandStatusBits(status),
                    })
                }
            ),
        any::<[u8; 8]>().prop_map(AllegroMessage::Serial),
        (0u8..4, prop::array::uniform4(any::<i16>()))
            .prop_map(|(finger, counts)| AllegroMessage::FingerPose { finger, counts }),
        (0u8..4, any::<[u8; 4]>())
            .prop_map(|(finger, celsius)| AllegroMessage::Temperature { finger, celsius }),
    ]
}

/// The ids the codec knows, with any device bits.
fn known_id() -> impl Strategy<Value = u16> {
    let messages = vec![
        msg::SYSTEM_ON,
        msg::SYSTEM_OFF,
        msg::SET_TORQUE,
        msg::SET_TORQUE + 3,
        msg::SET_PERIOD,
        msg::CONFIG,
        msg::HAND_INFO,
        msg::SERIAL,
        msg::FINGER_POSE,
        msg::FINGER_POSE + 3,
        msg::IMU,
        msg::TEMPERATURE,
        msg::TEMPERATURE + 3,
    ];
    (prop::sample::select(messages), 0u16..4).prop_map(|(m, d)| (m << 2) | d)
}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn allegro_arbitrary_frames(
        id in prop_oneof![known_id(), 0u16..0x800],
        data in prop::collection::vec(any::<u8>(), 0..=8),
        remote in any::<bool>(),
    ) {
        let frame = if remote { CanFrame::remote(id, data.len() as u8) } else { CanFrame::data(id, &data) };
        let frame = frame.ok_or_else(|| TestCaseError::fail("an 11-bit id and 8 bytes make a frame"))?;
        check_can_frame(&frame)?;
    }

    #[test]
    fn allegro_messages_round_trip_and_survive_mutation(
        message in allegro_message(),
        device in 0u8..4,
        edits in mutations(),
        id_flip in 0u16..0x800,
    ) {
        let frame = message.encode(device);
        prop_assert_eq!(AllegroMessage::decode(&frame), Ok((device, message.clone())));
        let mut data = frame.payload().to_vec();
        apply(&mut data, &edits);
        data.truncate(8);
        for id in [frame.id(), frame.id() ^ id_flip] {
            if let Some(mutated) = CanFrame::data(id, &data) {
                check_can_frame(&mutated)?;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Trigger box lines.

/// The line a parsed box line came from, in its canonical form.
fn box_line_text(line: &BoxLine) -> String {
    match line {
        BoxLine::Hello { firmware, outputs } => format!("HELLO rig-trigger {firmware} {outputs}"),
        BoxLine::Ok { command, value } => format!("OK {command} {value}"),
        BoxLine::Err { reason } => format!("ERR {reason}"),
        BoxLine::Pulse { id, box_time_us } => format!("P {id} {box_time_us}"),
    }
}

fn check_box_line(line: &str) -> Result<(), TestCaseError> {
    if let Ok(parsed) = protocol::parse_box_line(line) {
        let again = protocol::encode(&box_line_text(&parsed));
        prop_assert_eq!(
            protocol::parse_box_line(again.trim_end_matches('\n')),
            Ok(parsed)
        );
    }
    if let Ok(command) = Command::parse(line) {
        if let Command::Start { hz } = command {
            prop_assert!(protocol::RATE_RANGE.contains(&hz));
        }
        prop_assert_eq!(Command::parse(command.line().trim_end()), Ok(command));
    }
    Ok(())
}

fn box_line() -> impl Strategy<Value = String> {
    let text = prop_oneof![
        (any::<u64>(), any::<u64>()).prop_map(|(id, t)| format!("P {id} {t}")),
        Just(format!("P {} 0", u64::MAX)),
        ("[0-9.]{0,6}", any::<u32>()).prop_map(|(f, o)| format!("HELLO rig-trigger {f} {o}")),
        ("[A-Z]{1,6}", "[0-9]{0,6}").prop_map(|(c, v)| format!("OK {c} {v}")),
        "[ -~]{0,30}".prop_map(|r| format!("ERR {r}")),
        prop_oneof![Just("HELLO"), Just("STOP"), Just("COUNT")].prop_map(str::to_owned),
        f64_any().prop_map(|hz| format!("START {hz}")),
        "START [0-9.eE+-]{0,8}",
    ];
    (text, any::<bool>()).prop_map(|(t, sum)| {
        if sum {
            protocol::encode(&t).trim_end().to_owned()
        } else {
            t
        }
    })
}

proptest! {
    #![proptest_config(config(1024))]

    #[test]
    fn trigger_arbitrary_lines(line in prop_oneof![any::<String>(), prop::collection::vec(any::<u8>(), 0..80)
        .prop_map(|b| String::from_utf8_lossy(&b).into_owned())]) {
        check_box_line(&line)?;
    }

    #[test]
    fn trigger_valid_lines_round_trip_and_survive_mutation(line in box_line(), edits in mutations()) {
        check_box_line(&line)?;
        let mut bytes = line.into_bytes();
        apply(&mut bytes, &edits);
        check_box_line(&String::from_utf8_lossy(&bytes))?;
    }
}

/// A trigger box on a pseudo-terminal that answers `HELLO` and then says whatever a test writes,
/// so that the driver's own line reader (not only the parser) gets fuzzed lines.
struct FakeBox {
    master: std::fs::File,
    path: String,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    responder: Option<std::thread::JoinHandle<()>>,
    _slave: std::os::fd::OwnedFd,
}

impl FakeBox {
    fn start() -> Self {
        use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
        let pty = nix::pty::openpty(None, None).unwrap_or_else(|e| panic!("openpty: {e}"));
        let mut termios = tcgetattr(&pty.slave).unwrap_or_else(|e| panic!("tcgetattr: {e}"));
        cfmakeraw(&mut termios);
        tcsetattr(&pty.slave, SetArg::TCSANOW, &termios).unwrap_or_else(|e| panic!("{e}"));
        let path = nix::unistd::ttyname(&pty.slave)
            .unwrap_or_else(|e| panic!("ttyname: {e}"))
            .to_string_lossy()
            .into_owned();
        let master = std::fs::File::from(pty.master);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let responder = {
            let mut master = master.try_clone().unwrap_or_else(|e| panic!("{e}"));
            let stop = stop.clone();
            std::thread::spawn(move || {
                use std::io::{Read, Write};
                use std::os::fd::AsFd;
                let mut line = Vec::new();
                let mut buffer = [0u8; 256];
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    let mut fds = [nix::poll::PollFd::new(
                        master.as_fd(),
                        nix::poll::PollFlags::POLLIN,
                    )];
                    if !matches!(nix::poll::poll(&mut fds, nix::poll::PollTimeout::from(20u8)), Ok(n) if n > 0)
                    {
                        continue;
                    }
                    let Ok(n) = master.read(&mut buffer) else {
                        std::thread::sleep(std::time::Duration::from_millis(5));
                        continue;
                    };
                    for &b in &buffer[..n] {
                        if b != b'\n' {
                            line.push(b);
                            continue;
                        }
                        let text = String::from_utf8_lossy(&line).into_owned();
                        line.clear();
                        if Command::parse(&text) == Ok(Command::Hello) {
                            let _ = master
                                .write_all(protocol::encode("HELLO rig-trigger 1.0 16").as_bytes());
                        }
                    }
                }
            })
        };
        Self {
            master,
            path,
            stop,
            responder: Some(responder),
            _slave: pty.slave,
        }
    }

    fn say(&mut self, bytes: &[u8]) {
        use std::io::Write;
        self.master
            .write_all(bytes)
            .unwrap_or_else(|e| panic!("cannot write to the fake box: {e}"));
    }
}

impl Drop for FakeBox {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.responder.take() {
            let _ = t.join();
        }
    }
}

/// Feeds `lines` to the driver's reader, then a valid pulse: the reader must still be alive to
/// deliver it (a panic in the reader thread ends the pulse stream instead).
fn reader_survives(lines: &[Vec<u8>]) -> Result<(), TestCaseError> {
    // A watchdog: a stalled case fails (its thread is left behind) instead of hanging the run.
    let (done, result) = std::sync::mpsc::channel();
    let owned = lines.to_vec();
    std::thread::spawn(move || {
        let _ = done.send(reader_survives_inner(&owned));
    });
    result
        .recv_timeout(std::time::Duration::from_secs(20))
        .unwrap_or_else(|_| {
            Err(TestCaseError::fail(
                "stalled for 20 s (opening the box, feeding it or dropping the driver)",
            ))
        })
}

fn reader_survives_inner(lines: &[Vec<u8>]) -> Result<(), TestCaseError> {
    use drivers::trigger::driver::{PulseEvent, TriggerBox};
    let mut fake = FakeBox::start();
    let (mut trigger, _) =
        TriggerBox::open(&fake.path).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let pulses = trigger
        .take_pulses()
        .ok_or_else(|| TestCaseError::fail("no pulse stream"))?;
    for line in lines {
        let mut line: Vec<u8> = line.iter().copied().filter(|b| *b != b'\n').collect();
        line.push(b'\n');
        fake.say(&line);
    }
    fake.say(protocol::encode("P 0 123456789").as_bytes());
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    loop {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        match pulses.recv_timeout(left) {
            Ok(PulseEvent::Pulse(p)) if p.id == 0 && p.box_time_us == 123_456_789 => return Ok(()),
            Ok(PulseEvent::Pulse(_)) => {}
            Ok(PulseEvent::Disconnected(e)) => {
                return Err(TestCaseError::fail(format!(
                    "the box was reported gone: {e}"
                )));
            }
            Err(e) => {
                return Err(TestCaseError::fail(format!(
                    "the reader delivered no pulse after the lines ({e}): did its thread die?"
                )));
            }
        }
    }
}

proptest! {
    // A pseudo-terminal and a driver per case (about 50 ms): a long run's count / 200.
    #![proptest_config(ProptestConfig { max_shrink_iters: 16, ..config_scaled(24, 200) })]

    /// The driver's reader thread on arbitrary and on valid lines, mutated: it never dies.
    #[test]
    fn trigger_reader_survives_any_lines(lines in prop::collection::vec(prop_oneof![
        box_line().prop_map(String::into_bytes),
        (box_line(), mutations()).prop_map(|(l, m)| { let mut b = l.into_bytes(); apply(&mut b, &m); b }),
        prop::collection::vec(any::<u8>(), 0..300),
    ], 1..8)) {
        reader_survives(&lines)?;
    }
}

// ---------------------------------------------------------------------------------------------
// Regression cases the fuzzing found (none in the decoders of this file so far) and edges named
// by the issue.

/// A frame whose length field claims the maximum must wait for its bytes, not allocate them.
#[test]
fn an_xarm_frame_declaring_the_largest_length_waits_without_allocating() {
    let mut buffer = vec![0, 1, 0, 2, 0x0F, 0xFA, 0x0C];
    assert_eq!(RequestFrame::take(&mut buffer), Ok(None));
    assert_eq!(buffer.len(), 7);
    let mut buffer = vec![0, 1, 0, 2, 0xFF, 0xFF, 0x0C];
    assert!(matches!(
        RequestFrame::take(&mut buffer),
        Err(CodecError::FrameLength { length: 0xFFFF, .. })
    ));
}

/// A report stream whose first length is u32::MAX is refused at once, not buffered towards it.
#[test]
fn an_xarm_report_declaring_four_gigabytes_is_refused() {
    for kind in KINDS {
        let mut stream = ReportStream::new(kind);
        stream.push(&u32::MAX.to_be_bytes());
        assert!(matches!(
            stream.next_report(),
            Err(CodecError::ReportLength { .. })
        ));
    }
}

/// An MVN scale datagram declaring 2³² − 1 segments ends at its payload, without allocating them.
#[test]
fn an_mvn_scale_count_of_four_billion_is_a_typed_error() {
    let header = Header {
        message_type: 13,
        sample_counter: 0,
        datagram_index: 0,
        last_datagram: true,
        item_count: 0,
        time_code_ms: 0,
        character_id: 0,
        body_segments: 23,
        props: 0,
        finger_segments: 40,
        payload_size: 4,
    };
    let mut bytes = Vec::new();
    header.encode(&mut bytes);
    bytes.extend(u32::MAX.to_be_bytes());
    assert!(Datagram::decode(&bytes).is_err());
}

/// Found by `xarm_valid_reports_survive_mutation`: a rich packet whose firmware bytes are not
/// UTF-8 decodes (to U+FFFD characters) and re-encodes without a panic.
#[test]
fn a_rich_report_with_a_non_utf8_firmware_string_decodes() {
    let mut packet = Report::default().encode(ReportKind::Rich);
    packet[FIRMWARE].copy_from_slice(&[0xFF; 30]);
    let report = Report::decode(&packet, ReportKind::Rich).unwrap_or_else(|e| panic!("{e}"));
    let firmware = report
        .rich
        .as_ref()
        .map(|r| r.firmware.clone())
        .unwrap_or_default();
    assert_eq!(firmware.chars().count(), 30);
    assert_eq!(report.encode(ReportKind::Rich).len(), RICH_LEN);
}

/// Found by `trigger_reader_survives_any_lines`: the largest pulse id a line can carry. The
/// reader counts the next id as `id + 1`, which overflows (a panic in a debug build: the reader
/// thread dies and the pulse stream with it; a silent wrap in a release build).
#[test]
fn a_pulse_id_of_u64_max_does_not_kill_the_reader() {
    let line = format!("P {} 0", u64::MAX);
    reader_survives(&[protocol::encode(&line).into_bytes()]).unwrap_or_else(|e| panic!("{e}"));
}

/// The largest pulse id a box can send parses.
#[test]
fn a_pulse_id_of_u64_max_parses() {
    let line = protocol::encode(&format!("P {} 0", u64::MAX));
    assert_eq!(
        protocol::parse_box_line(line.trim_end()),
        Ok(BoxLine::Pulse {
            id: u64::MAX,
            box_time_us: 0
        })
    );
}
