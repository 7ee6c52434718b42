//! How the cameras' videos are encoded: Motion-JPEG by default, lossless FFV1 or H.264 by choice.
//!
//! Every codec goes into the same `camNN.avi` container (FFV1 and H.264 through OpenCV's
//! `VideoWriter`, Motion-JPEG through our own writer), so every
//! reader of an episode (the exporter, recovery, the vision commands) opens them alike and a
//! video says its own codec (its FourCC). The trade-off, measured with `rig bench video` and given
//! in docs/episodes.md:
//!
//! - **Motion-JPEG** (default): every frame is a JPEG of its own (libjpeg-turbo, quality 90; a
//!   grey camera's frames as grey JPEGs), handed to the operating system as it is written, so a
//!   crash loses no frame that was written; the cheapest on the CPU, and the largest files. The
//!   AVI around them is written by the `mjpeg` module (OpenCV's writers: see there why not).
//! - **FFV1**: lossless (every pixel as the camera gave it), intra-only; through FFmpeg.
//! - **H.264** (libx264 through FFmpeg): the smallest files, the most CPU per frame; the encoder
//!   holds frames back for its look-ahead, so a crash loses those, and a seek decodes from the
//!   last keyframe.

use std::fmt;

use opencv::videoio::{CAP_FFMPEG, VideoWriter};
use serde::{Deserialize, Serialize};

/// A camera video's codec.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VideoCodec {
    /// Motion-JPEG: libjpeg-turbo's frames in our AVI writer.
    #[default]
    Mjpeg,
    /// FFV1, lossless, through FFmpeg.
    Ffv1,
    /// H.264 (libx264), through FFmpeg.
    H264,
}

impl VideoCodec {
    /// Every codec, the default first.
    pub const ALL: [VideoCodec; 3] = [VideoCodec::Mjpeg, VideoCodec::Ffv1, VideoCodec::H264];

    /// Its name on the command line and in the docs.
    pub fn name(self) -> &'static str {
        match self {
            VideoCodec::Mjpeg => "mjpeg",
            VideoCodec::Ffv1 => "ffv1",
            VideoCodec::H264 => "h264",
        }
    }

    /// The codec named `name` (as [`VideoCodec::name`] gives it).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.name() == name)
    }

    /// The FourCC written into the AVI.
    pub(crate) fn fourcc_chars(self) -> [char; 4] {
        match self {
            VideoCodec::Mjpeg => ['M', 'J', 'P', 'G'],
            VideoCodec::Ffv1 => ['F', 'F', 'V', '1'],
            VideoCodec::H264 => ['H', '2', '6', '4'],
        }
    }

    /// The codec whose FourCC OpenCV reports for a video (`CAP_PROP_FOURCC`), if it is one of
    /// ours (FFmpeg reports H.264 in an AVI as `H264` or `avc1`).
    pub fn of_fourcc(code: i32) -> Option<Self> {
        let bytes = code.to_le_bytes();
        let text: String = bytes.iter().map(|b| char::from(*b)).collect();
        match text.to_ascii_uppercase().as_str() {
            "MJPG" => Some(VideoCodec::Mjpeg),
            "FFV1" => Some(VideoCodec::Ffv1),
            "H264" | "AVC1" | "X264" => Some(VideoCodec::H264),
            _ => None,
        }
    }

    /// OpenCV's FourCC code for the writer.
    pub(crate) fn fourcc(self) -> opencv::Result<i32> {
        let [a, b, c, d] = self.fourcc_chars();
        VideoWriter::fourcc(a, b, c, d)
    }

    /// The OpenCV back-end that writes it (FFV1, H.264; Motion-JPEG has its own writer).
    pub(crate) fn backend(self) -> i32 {
        CAP_FFMPEG
    }
}

impl fmt::Display for VideoCodec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_fourccs_round_trip() {
        for codec in VideoCodec::ALL {
            assert_eq!(VideoCodec::parse(codec.name()), Some(codec));
            let code = codec.fourcc().unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(VideoCodec::of_fourcc(code), Some(codec));
        }
        assert_eq!(VideoCodec::parse("av1"), None);
        assert_eq!(
            VideoCodec::of_fourcc(i32::from_le_bytes(*b"avc1")),
            Some(VideoCodec::H264)
        );
        assert_eq!(VideoCodec::of_fourcc(0), None);
        assert_eq!(VideoCodec::default(), VideoCodec::Mjpeg);
    }

    /// Each codec writes an AVI that OpenCV's FFmpeg reader decodes frame for frame, which says
    /// its codec; FFV1 gives back every pixel.
    #[test]
    fn every_codec_writes_a_video_that_reads_back() {
        use opencv::core::{CV_8UC3, Mat, Scalar};
        use opencv::prelude::*;
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let frame = |k: i32| {
            let mut m = Mat::new_rows_cols_with_default(48, 64, CV_8UC3, Scalar::all(0.0))
                .unwrap_or_else(|e| panic!("{e}"));
            for (i, v) in m
                .data_bytes_mut()
                .unwrap_or_else(|e| panic!("{e}"))
                .iter_mut()
                .enumerate()
            {
                *v = ((i as i32 * 7 + k * 13) % 251) as u8;
            }
            m
        };
        for codec in VideoCodec::ALL {
            let path = dir.path().join(format!("{codec}.avi"));
            let mut video = crate::VideoRecorder::create_with(&path, 30.0, 64, 48, codec)
                .unwrap_or_else(|e| panic!("{codec}: {e}"));
            for k in 0..12 {
                video
                    .write(&frame(k))
                    .unwrap_or_else(|e| panic!("{codec}: {e}"));
            }
            assert_eq!(video.finish().unwrap_or_else(|e| panic!("{e}")), 12);
            assert_eq!(crate::video_codec(&path), Some(codec), "{codec}");
            let mut read = Vec::new();
            crate::for_each_frame(&path, |m| {
                read.push(m.try_clone().unwrap_or_else(|e| panic!("{e}")));
                Ok(())
            })
            .unwrap_or_else(|e| panic!("{codec}: {e}"));
            assert_eq!(read.len(), 12, "{codec}");
            if codec == VideoCodec::Ffv1 {
                let (a, b) = (frame(5), &read[5]);
                assert_eq!(
                    a.data_bytes().unwrap_or_else(|e| panic!("{e}")),
                    b.data_bytes().unwrap_or_else(|e| panic!("{e}")),
                    "FFV1 is not lossless"
                );
            }
        }
    }
}
