//! The Xsens MVN network streaming protocol (spec rev. N, 2018): the 24-byte header, pose
//! quaternion datagrams (type 02), scale information (type 13), multi-datagram reassembly by
//! sample counter, and unknown types skipped by their payload size. Everything is big-endian;
//! strings are an i32 byte length followed by UTF-8 without a terminator.

use std::collections::BTreeMap;

/// Bytes of the header.
pub const HEADER_LEN: usize = 24;
/// Bytes of one type-02 item.
pub const POSE_ITEM_LEN: usize = 32;
/// The default streaming port.
pub const DEFAULT_PORT: u16 = 9763;
/// Body segments in every MVN sample.
pub const BODY_SEGMENTS: u8 = 23;
/// Finger segments per hand.
pub const FINGER_SEGMENTS_PER_HAND: usize = 20;

/// Message types (the two digits after "MXTP").
pub mod message_type {
    pub const POSE_EULER: u8 = 1;
    pub const POSE_QUATERNION: u8 = 2;
    pub const POINT_POSITIONS: u8 = 3;
    pub const CHARACTER_META: u8 = 12;
    pub const SCALE_INFO: u8 = 13;
    pub const JOINT_ANGLES: u8 = 20;
    pub const TIME_CODE: u8 = 25;
}

/// Body segment ids (index + 1).
pub mod segment {
    pub const PELVIS: i32 = 1;
    pub const RIGHT_HAND: i32 = 11;
    pub const LEFT_HAND: i32 = 15;
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GloveCodecError {
    #[error("MVN datagram of {0} bytes is shorter than its 24-byte header")]
    Truncated(usize),
    #[error("MVN datagram does not start with \"MXTP\" + two digits (got {0:?})")]
    BadMagic([u8; 6]),
    #[error("MVN datagram declares {declared} payload bytes but carries {actual}")]
    PayloadSize { declared: usize, actual: usize },
    #[error("MVN pose datagram: {payload} payload bytes for {items} items of 32 bytes")]
    ItemCount { items: usize, payload: usize },
    #[error("MVN scale datagram ends inside {0}")]
    ScaleTruncated(&'static str),
    #[error("MVN scale datagram: a name is not UTF-8 or has a negative length")]
    ScaleName,
}

/// The 24-byte header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    pub message_type: u8,
    pub sample_counter: u32,
    /// Index of this datagram within its sample (bits 0–6).
    pub datagram_index: u8,
    /// Bit 7: the last datagram of the sample.
    pub last_datagram: bool,
    pub item_count: u8,
    /// ms since the start of the recording.
    pub time_code_ms: u32,
    pub character_id: u8,
    pub body_segments: u8,
    pub props: u8,
    /// 0 or 40 (both hands).
    pub finger_segments: u8,
    pub payload_size: u16,
}

impl Header {
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(format!("MXTP{:02}", self.message_type % 100).as_bytes());
        out.extend_from_slice(&self.sample_counter.to_be_bytes());
        out.push((self.datagram_index & 0x7F) | if self.last_datagram { 0x80 } else { 0 });
        out.push(self.item_count);
        out.extend_from_slice(&self.time_code_ms.to_be_bytes());
        out.push(self.character_id);
        out.push(self.body_segments);
        out.push(self.props);
        out.push(self.finger_segments);
        out.extend_from_slice(&[0, 0]);
        out.extend_from_slice(&self.payload_size.to_be_bytes());
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, GloveCodecError> {
        if bytes.len() < HEADER_LEN {
            return Err(GloveCodecError::Truncated(bytes.len()));
        }
        let mut magic = [0u8; 6];
        magic.copy_from_slice(&bytes[..6]);
        if &magic[..4] != b"MXTP" || !magic[4].is_ascii_digit() || !magic[5].is_ascii_digit() {
            return Err(GloveCodecError::BadMagic(magic));
        }
        let be32 =
            |i: usize| u32::from_be_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        Ok(Self {
            message_type: (magic[4] - b'0') * 10 + (magic[5] - b'0'),
            sample_counter: be32(6),
            datagram_index: bytes[10] & 0x7F,
            last_datagram: bytes[10] & 0x80 != 0,
            item_count: bytes[11],
            time_code_ms: be32(12),
            character_id: bytes[16],
            body_segments: bytes[17],
            props: bytes[18],
            finger_segments: bytes[19],
            payload_size: u16::from_be_bytes([bytes[22], bytes[23]]),
        })
    }
}

/// One type-02 item: a segment's position and orientation (w, x, y, z) in the MVN world (z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentPose {
    pub segment_id: i32,
    /// In the stream's units (the spec says cm; MVN sends metres in practice).
    pub position: [f32; 3],
    pub quaternion: [f32; 4],
}

impl SegmentPose {
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.segment_id.to_be_bytes());
        for v in self.position.iter().chain(&self.quaternion) {
            out.extend_from_slice(&v.to_be_bytes());
        }
    }

    fn decode(b: &[u8]) -> Self {
        let f = |i: usize| f32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Self {
            segment_id: i32::from_be_bytes([b[0], b[1], b[2], b[3]]),
            position: [f(4), f(8), f(12)],
            quaternion: [f(16), f(20), f(24), f(28)],
        }
    }
}

/// A segment of the scale information: its origin in the ideal T-pose (all orientations identity).
#[derive(Debug, Clone, PartialEq)]
pub struct ScaleSegment {
    pub name: String,
    pub origin: [f32; 3],
}

/// A named point of the scale information, relative to its segment's origin in the T-pose.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalePoint {
    pub segment_id: u16,
    pub point_id: u16,
    pub name: String,
    pub flags: u32,
    pub offset: [f32; 3],
}

/// The payload of a type-13 datagram (a full set usually spans several: segments first, then
/// points).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScaleInfo {
    pub segments: Vec<ScaleSegment>,
    pub points: Vec<ScalePoint>,
}

fn put_string(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as i32).to_be_bytes());
    out.extend_from_slice(s.as_bytes());
}

struct Cursor<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Cursor<'_> {
    fn take(&mut self, n: usize, what: &'static str) -> Result<&[u8], GloveCodecError> {
        let end = self
            .at
            .checked_add(n)
            .ok_or(GloveCodecError::ScaleTruncated(what))?;
        let slice = self
            .bytes
            .get(self.at..end)
            .ok_or(GloveCodecError::ScaleTruncated(what))?;
        self.at = end;
        Ok(slice)
    }
    fn u16(&mut self, what: &'static str) -> Result<u16, GloveCodecError> {
        let b = self.take(2, what)?;
        Ok(u16::from_be_bytes([b[0], b[1]]))
    }
    fn u32(&mut self, what: &'static str) -> Result<u32, GloveCodecError> {
        let b = self.take(4, what)?;
        Ok(u32::from_be_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn vec3(&mut self, what: &'static str) -> Result<[f32; 3], GloveCodecError> {
        let b = self.take(12, what)?;
        let f = |i: usize| f32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        Ok([f(0), f(4), f(8)])
    }
    fn string(&mut self, what: &'static str) -> Result<String, GloveCodecError> {
        let len = self.u32(what)? as i32;
        if len < 0 {
            return Err(GloveCodecError::ScaleName);
        }
        let b = self.take(len as usize, what)?;
        String::from_utf8(b.to_vec()).map_err(|_| GloveCodecError::ScaleName)
    }
}

impl ScaleInfo {
    pub fn encode(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&(self.segments.len() as u32).to_be_bytes());
        for s in &self.segments {
            put_string(out, &s.name);
            for v in s.origin {
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
        out.extend_from_slice(&(self.points.len() as u32).to_be_bytes());
        for p in &self.points {
            out.extend_from_slice(&p.segment_id.to_be_bytes());
            out.extend_from_slice(&p.point_id.to_be_bytes());
            put_string(out, &p.name);
            out.extend_from_slice(&p.flags.to_be_bytes());
            for v in p.offset {
                out.extend_from_slice(&v.to_be_bytes());
            }
        }
    }

    pub fn decode(payload: &[u8]) -> Result<Self, GloveCodecError> {
        let mut c = Cursor {
            bytes: payload,
            at: 0,
        };
        let mut info = ScaleInfo::default();
        let segments = c.u32("the segment count")?;
        for _ in 0..segments {
            let name = c.string("a segment name")?;
            let origin = c.vec3("a segment origin")?;
            info.segments.push(ScaleSegment { name, origin });
        }
        let points = c.u32("the point count")?;
        for _ in 0..points {
            let segment_id = c.u16("a point's segment id")?;
            let point_id = c.u16("a point id")?;
            let name = c.string("a point name")?;
            let flags = c.u32("point flags")?;
            let offset = c.vec3("a point offset")?;
            info.points.push(ScalePoint {
                segment_id,
                point_id,
                name,
                flags,
                offset,
            });
        }
        Ok(info)
    }
}

/// A decoded datagram.
#[derive(Debug, Clone, PartialEq)]
pub enum Datagram {
    Pose {
        header: Header,
        items: Vec<SegmentPose>,
    },
    Scale {
        header: Header,
        info: ScaleInfo,
    },
    /// A known-length payload of a type this crate does not read.
    Skipped {
        header: Header,
    },
}

impl Datagram {
    pub fn decode(bytes: &[u8]) -> Result<Self, GloveCodecError> {
        let header = Header::decode(bytes)?;
        let payload = &bytes[HEADER_LEN..];
        let declared = header.payload_size as usize;
        if payload.len() < declared {
            return Err(GloveCodecError::PayloadSize {
                declared,
                actual: payload.len(),
            });
        }
        let payload = &payload[..declared];
        match header.message_type {
            message_type::POSE_QUATERNION => {
                let items = header.item_count as usize;
                if payload.len() != items * POSE_ITEM_LEN {
                    return Err(GloveCodecError::ItemCount {
                        items,
                        payload: payload.len(),
                    });
                }
                Ok(Datagram::Pose {
                    header,
                    items: payload
                        .chunks_exact(POSE_ITEM_LEN)
                        .map(SegmentPose::decode)
                        .collect(),
                })
            }
            message_type::SCALE_INFO => Ok(Datagram::Scale {
                header,
                info: ScaleInfo::decode(payload)?,
            }),
            _ => Ok(Datagram::Skipped { header }),
        }
    }

    /// Type-02 datagrams of one sample, split so that none exceeds `max_datagram` bytes.
    pub fn encode_pose_sample(
        mut header: Header,
        items: &[SegmentPose],
        max_datagram: usize,
    ) -> Vec<Vec<u8>> {
        let per = ((max_datagram.saturating_sub(HEADER_LEN)) / POSE_ITEM_LEN).clamp(1, 255);
        let chunks: Vec<&[SegmentPose]> = items.chunks(per).collect();
        let count = chunks.len().max(1);
        let mut out = Vec::with_capacity(count);
        for (i, chunk) in chunks.iter().enumerate() {
            header.message_type = message_type::POSE_QUATERNION;
            header.datagram_index = i as u8;
            header.last_datagram = i + 1 == count;
            header.item_count = chunk.len() as u8;
            header.payload_size = (chunk.len() * POSE_ITEM_LEN) as u16;
            let mut bytes = Vec::with_capacity(HEADER_LEN + chunk.len() * POSE_ITEM_LEN);
            header.encode(&mut bytes);
            for item in *chunk {
                item.encode(&mut bytes);
            }
            out.push(bytes);
        }
        out
    }

    /// One type-13 datagram.
    pub fn encode_scale(mut header: Header, info: &ScaleInfo) -> Vec<u8> {
        let mut payload = Vec::new();
        info.encode(&mut payload);
        header.message_type = message_type::SCALE_INFO;
        header.item_count = (info.segments.len() + info.points.len()).min(255) as u8;
        header.payload_size = payload.len().min(u16::MAX as usize) as u16;
        let mut bytes = Vec::with_capacity(HEADER_LEN + payload.len());
        header.encode(&mut bytes);
        bytes.extend_from_slice(&payload);
        bytes
    }
}

/// Joins the datagrams of a pose sample; whole samples come out in sample-counter order.
#[derive(Debug, Default)]
pub struct Reassembler {
    partial: BTreeMap<u32, Partial>,
    /// Incomplete samples dropped because a later sample completed first.
    pub dropped_incomplete: u64,
}

#[derive(Debug, Default)]
struct Partial {
    header: Option<Header>,
    parts: BTreeMap<u8, Vec<SegmentPose>>,
    last_index: Option<u8>,
}

/// A complete pose sample.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseSample {
    /// The header of the first datagram.
    pub header: Header,
    pub items: Vec<SegmentPose>,
}

impl Reassembler {
    /// Adds one pose datagram; returns the sample it completes.
    pub fn push(&mut self, header: Header, items: Vec<SegmentPose>) -> Option<PoseSample> {
        let counter = header.sample_counter;
        let entry = self.partial.entry(counter).or_default();
        if header.datagram_index == 0 || entry.header.is_none() {
            entry.header = Some(header);
        }
        if header.last_datagram {
            entry.last_index = Some(header.datagram_index);
        }
        entry.parts.insert(header.datagram_index, items);
        let complete = entry
            .last_index
            .is_some_and(|last| (0..=last).all(|i| entry.parts.contains_key(&i)));
        if !complete {
            // Bound the memory: keep at most a few samples in flight.
            while self.partial.len() > 8 {
                if let Some((&oldest, _)) = self.partial.iter().next() {
                    self.partial.remove(&oldest);
                    self.dropped_incomplete += 1;
                }
            }
            return None;
        }
        let done = self.partial.remove(&counter)?;
        // Older incomplete samples will not complete any more.
        let older: Vec<u32> = self.partial.range(..counter).map(|(k, _)| *k).collect();
        for k in older {
            self.partial.remove(&k);
            self.dropped_incomplete += 1;
        }
        let mut header = done.header?;
        let items: Vec<SegmentPose> = done.parts.into_values().flatten().collect();
        header.item_count = items.len().min(255) as u8;
        Some(PoseSample { header, items })
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn header(counter: u32) -> Header {
        Header {
            message_type: 2,
            sample_counter: counter,
            datagram_index: 0,
            last_datagram: true,
            item_count: 0,
            time_code_ms: 1234,
            character_id: 0,
            body_segments: 23,
            props: 0,
            finger_segments: 40,
            payload_size: 0,
        }
    }

    /// A single-datagram sample, written byte by byte from the spec's tables.
    #[test]
    fn golden_single_datagram() -> Result<(), GloveCodecError> {
        let mut bytes = b"MXTP02".to_vec();
        bytes.extend([0, 0, 0, 7]); // sample counter 7
        bytes.push(0x80); // the only (last) datagram
        bytes.push(2); // two items
        bytes.extend([0, 0, 0x03, 0xE8]); // time code 1000 ms
        bytes.extend([0, 23, 0, 40, 0, 0]); // character 0, 23 segments, 0 props, 40 fingers
        bytes.extend([0, 64]); // payload 64 bytes
        // Pelvis at (0, 0, 0.95), identity.
        bytes.extend([0, 0, 0, 1]);
        bytes.extend([0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0x73, 0x33, 0x33]);
        bytes.extend([0x3F, 0x80, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]);
        // Right hand at (0.1, -0.5, 1.2), a half turn about z: (w, x, y, z) = (0, 0, 0, 1).
        bytes.extend([0, 0, 0, 11]);
        bytes.extend([
            0x3D, 0xCC, 0xCC, 0xCD, 0xBF, 0, 0, 0, 0x3F, 0x99, 0x99, 0x9A,
        ]);
        bytes.extend([0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0x80, 0, 0]);
        let Datagram::Pose { header, items } = Datagram::decode(&bytes)? else {
            panic!("not a pose datagram");
        };
        assert_eq!(header.sample_counter, 7);
        assert!(header.last_datagram && header.datagram_index == 0);
        assert_eq!(header.time_code_ms, 1000);
        assert_eq!((header.body_segments, header.finger_segments), (23, 40));
        assert_eq!(items[0].segment_id, 1);
        assert_eq!(items[0].position, [0.0, 0.0, 0.95]);
        assert_eq!(items[1].segment_id, 11);
        assert_eq!(items[1].position, [0.1, -0.5, 1.2]);
        assert_eq!(items[1].quaternion, [0.0, 0.0, 0.0, 1.0]);
        // Our encoder writes the same bytes.
        let again = Datagram::encode_pose_sample(header, &items, 1500);
        assert_eq!(again, vec![bytes]);
        Ok(())
    }

    /// A full sample of 63 items (23 body segments + 40 finger segments) is 2040 bytes: over a
    /// 1500-byte MTU it takes two datagrams (counters 0, 0x81); over smaller ones three (0, 1, 0x82).
    #[test]
    fn golden_multi_datagram_sample() {
        let items: Vec<SegmentPose> = (1..=63)
            .map(|id| SegmentPose {
                segment_id: id,
                position: [id as f32, 0.0, 0.0],
                quaternion: [1.0, 0.0, 0.0, 0.0],
            })
            .collect();
        let datagrams = Datagram::encode_pose_sample(header(9), &items, 1500);
        assert_eq!(datagrams.len(), 2);
        assert_eq!(datagrams[0][10], 0x00);
        assert_eq!(datagrams[1][10], 0x81);
        assert_eq!(datagrams[0][11], 46); // (1500 − 24) / 32
        assert!(datagrams.iter().all(|d| d.len() <= 1500));
        let small = Datagram::encode_pose_sample(header(9), &items, 24 + 32 * 25);
        assert_eq!(
            small.iter().map(|d| d[10]).collect::<Vec<_>>(),
            vec![0x00, 0x01, 0x82]
        );

        // Reassembly, out of order and interleaved with the next sample.
        let mut r = Reassembler::default();
        let mut decoded: Vec<(Header, Vec<SegmentPose>)> = small
            .iter()
            .map(|d| match Datagram::decode(d) {
                Ok(Datagram::Pose { header, items }) => (header, items),
                other => panic!("{other:?}"),
            })
            .collect();
        decoded.swap(0, 2);
        assert!(r.push(decoded[0].0, decoded[0].1.clone()).is_none());
        assert!(r.push(decoded[1].0, decoded[1].1.clone()).is_none());
        let sample = r.push(decoded[2].0, decoded[2].1.clone());
        let sample = sample.unwrap_or_else(|| panic!("sample incomplete"));
        assert_eq!(sample.items, items);
        assert_eq!(sample.header.sample_counter, 9);
    }

    #[test]
    fn unknown_types_are_skipped_by_size_and_garbage_is_refused() {
        let mut bytes = b"MXTP24".to_vec();
        bytes.extend([0; 16]);
        bytes.extend([0, 12]);
        bytes.extend([0; 12]);
        assert!(matches!(
            Datagram::decode(&bytes),
            Ok(Datagram::Skipped { .. })
        ));
        assert_eq!(
            Datagram::decode(&bytes[..20]),
            Err(GloveCodecError::Truncated(20))
        );
        assert!(matches!(
            Datagram::decode(&bytes[..30]),
            Err(GloveCodecError::PayloadSize {
                declared: 12,
                actual: 6
            })
        ));
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert!(matches!(
            Datagram::decode(&bad),
            Err(GloveCodecError::BadMagic(_))
        ));
        let mut pose = bytes.clone();
        pose[4..6].copy_from_slice(b"02");
        pose[11] = 1; // one item would need 32 bytes
        assert!(matches!(
            Datagram::decode(&pose),
            Err(GloveCodecError::ItemCount { .. })
        ));
    }

    #[test]
    fn scale_info_round_trip() -> Result<(), GloveCodecError> {
        let info = ScaleInfo {
            segments: vec![ScaleSegment {
                name: "Pelvis".into(),
                origin: [0.0, 0.0, 0.95],
            }],
            points: vec![ScalePoint {
                segment_id: 51,
                point_id: 1,
                name: "pRightSecondTip".into(),
                flags: 0,
                offset: [0.0, -0.02, 0.0],
            }],
        };
        let bytes = Datagram::encode_scale(header(0), &info);
        // Strings: i32 length + bytes, no terminator.
        assert_eq!(&bytes[24..28], &[0, 0, 0, 1]);
        assert_eq!(&bytes[28..32], &[0, 0, 0, 6]);
        assert_eq!(&bytes[32..38], b"Pelvis");
        let Datagram::Scale { info: back, .. } = Datagram::decode(&bytes)? else {
            panic!("not scale info");
        };
        assert_eq!(back, info);
        assert!(matches!(
            ScaleInfo::decode(&bytes[24..40]),
            Err(GloveCodecError::ScaleTruncated(_))
        ));
        Ok(())
    }

    proptest! {
        #[test]
        fn decoding_garbage_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
            let _ = Datagram::decode(&bytes);
            let mut with_magic = b"MXTP13".to_vec();
            with_magic.extend_from_slice(&bytes);
            let _ = Datagram::decode(&with_magic);
            let mut pose = b"MXTP02".to_vec();
            pose.extend_from_slice(&bytes);
            let _ = Datagram::decode(&pose);
        }

        #[test]
        fn truncated_datagrams_are_errors(cut in 0usize..(24 + 64)) {
            let items = [SegmentPose { segment_id: 1, position: [0.0; 3], quaternion: [1.0, 0.0, 0.0, 0.0] }; 2];
            let bytes = Datagram::encode_pose_sample(header(1), &items, 1500).remove(0);
            prop_assert!(Datagram::decode(&bytes[..cut]).is_err());
        }
    }
}
