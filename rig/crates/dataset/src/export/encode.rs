//! The LeRobot dataset's video encoding: [`VideoEncoding`] (codec, keyframe interval, pixel
//! format, quality; LeRobot 0.7's defaults by default) and the `ffmpeg` process that encodes a
//! camera's frames, piped to it as raw BGR video ([`FfmpegEncoder`]).
//!
//! LeRobot encodes with PyAV (`lerobot/configs/video.py`, `VideoEncoderConfig`: `libsvtav1`,
//! `yuv420p`, `g` = 2, `crf` = 30, preset 12 for SVT-AV1, `fast_decode` 0); the same options
//! through the `ffmpeg` program give the same stream: a keyframe every `g` frames, so that a
//! reader seeking to any frame decodes at most `g` − 1 frames before it.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::str::FromStr;
use std::thread::JoinHandle;

use crate::{Error, Result};

/// The encoders a LeRobot dataset's videos can be made with (LeRobot's software encoders).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoCodec {
    /// AV1 through SVT-AV1 (`libsvtav1`): LeRobot's default.
    SvtAv1,
    /// H.264 through x264 (`libx264`; LeRobot's `h264`).
    H264,
    /// H.265 through x265 (`libx265`; LeRobot's `hevc`).
    Hevc,
}

impl VideoCodec {
    /// The `ffmpeg` encoder's name (`-c:v`).
    pub fn encoder(self) -> &'static str {
        match self {
            Self::SvtAv1 => "libsvtav1",
            Self::H264 => "libx264",
            Self::Hevc => "libx265",
        }
    }

    /// The stream's codec as readers name it (`video.codec` in `info.json`, as LeRobot writes
    /// it from PyAV's `codec.canonical_name`).
    pub fn stream_name(self) -> &'static str {
        match self {
            Self::SvtAv1 => "av1",
            Self::H264 => "h264",
            Self::Hevc => "hevc",
        }
    }
}

impl std::fmt::Display for VideoCodec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.encoder())
    }
}

/// A codec name that is not one of [`VideoCodec`]'s.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown video codec {0:?}: use libsvtav1 (or av1), h264 (or libx264), hevc (or libx265)")]
pub struct UnknownCodec(pub String);

impl FromStr for VideoCodec {
    type Err = UnknownCodec;

    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        match s {
            "libsvtav1" | "av1" | "svtav1" => Ok(Self::SvtAv1),
            "h264" | "libx264" => Ok(Self::H264),
            "hevc" | "libx265" | "h265" => Ok(Self::Hevc),
            other => Err(UnknownCodec(other.to_owned())),
        }
    }
}

/// How the dataset's videos are encoded; [`Default`] is LeRobot 0.7's `VideoEncoderConfig()`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VideoEncoding {
    pub codec: VideoCodec,
    /// The stored pixel format (`yuv420p`, `yuv444p`, …).
    pub pix_fmt: String,
    /// The keyframe interval (GOP size), frames; `None` leaves it to the encoder.
    pub g: Option<u32>,
    /// The constant rate factor (lower: better quality, larger files); `None` leaves it to the
    /// encoder.
    pub crf: Option<u32>,
    /// The encoder's speed preset; `None`: 12 for SVT-AV1 (as LeRobot), the encoder's own else.
    pub preset: Option<String>,
    /// Fast-decode tuning: SVT-AV1's `fast-decode` level (0–2); for x264 / x265 non-zero sets
    /// `-tune fastdecode`.
    pub fast_decode: u8,
    /// The `ffmpeg` program (a name looked up on `PATH`, or a path).
    pub ffmpeg: PathBuf,
}

impl Default for VideoEncoding {
    fn default() -> Self {
        Self {
            codec: VideoCodec::SvtAv1,
            pix_fmt: "yuv420p".into(),
            g: Some(2),
            crf: Some(30),
            preset: None,
            fast_decode: 0,
            ffmpeg: PathBuf::from("ffmpeg"),
        }
    }
}

/// SVT-AV1's preset where none is given (LeRobot's `LIBSVTAV1_DEFAULT_PRESET`).
const SVTAV1_DEFAULT_PRESET: &str = "12";

impl VideoEncoding {
    /// The preset in effect.
    pub fn effective_preset(&self) -> Option<&str> {
        match (&self.preset, self.codec) {
            (Some(p), _) => Some(p.as_str()),
            (None, VideoCodec::SvtAv1) => Some(SVTAV1_DEFAULT_PRESET),
            (None, _) => None,
        }
    }

    /// Refuses values `ffmpeg` would refuse only after the first frames: a zero keyframe
    /// interval, a CRF outside the encoders' range, a fast-decode level over 2, a pixel format
    /// or preset that is not a plain word.
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &'static str, value: String, expected: &'static str| {
            Err(Error::BadVideoOption {
                option,
                value,
                expected,
            })
        };
        if self.g == Some(0) {
            return bad("keyframe interval", "0".into(), "at least 1 frame");
        }
        if let Some(crf) = self.crf
            && crf > 63
        {
            return bad(
                "crf",
                crf.to_string(),
                "0 to 63 (SVT-AV1), 0 to 51 (x264, x265)",
            );
        }
        if self.fast_decode > 2 {
            return bad("fast decode", self.fast_decode.to_string(), "0, 1 or 2");
        }
        let word = |s: &str| {
            !s.is_empty()
                && s.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        };
        if !word(&self.pix_fmt) {
            return bad(
                "pixel format",
                self.pix_fmt.clone(),
                "an ffmpeg pixel format such as yuv420p",
            );
        }
        if let Some(preset) = &self.preset
            && !word(preset)
        {
            return bad(
                "preset",
                preset.clone(),
                "a preset such as 12 (SVT-AV1) or veryfast (x264)",
            );
        }
        Ok(())
    }

    /// The output options of the `ffmpeg` command line, after `-i`.
    pub fn output_args(&self) -> Vec<String> {
        let mut args: Vec<String> = vec![
            "-c:v".into(),
            self.codec.encoder().into(),
            "-pix_fmt".into(),
            self.pix_fmt.clone(),
        ];
        if let Some(g) = self.g {
            args.extend(["-g".into(), g.to_string()]);
        }
        if let Some(crf) = self.crf {
            args.extend(["-crf".into(), crf.to_string()]);
        }
        if let Some(preset) = self.effective_preset() {
            args.extend(["-preset".into(), preset.to_owned()]);
        }
        match self.codec {
            VideoCodec::SvtAv1 => args.extend([
                "-svtav1-params".into(),
                format!("fast-decode={}", self.fast_decode),
            ]),
            VideoCodec::H264 | VideoCodec::Hevc if self.fast_decode > 0 => {
                args.extend(["-tune".into(), "fastdecode".into()]);
            }
            VideoCodec::H264 | VideoCodec::Hevc => {}
        }
        args
    }

    /// Checks that `ffmpeg` runs and has the codec's encoder (`ffmpeg -encoders`).
    pub fn check_ffmpeg(&self) -> Result<()> {
        let output = Command::new(&self.ffmpeg)
            .args(["-hide_banner", "-encoders"])
            .stdin(Stdio::null())
            .output()
            .map_err(|source| Error::FfmpegMissing {
                program: self.ffmpeg.clone(),
                source,
            })?;
        let listing = String::from_utf8_lossy(&output.stdout);
        let encoder = self.codec.encoder();
        let has = listing
            .lines()
            .any(|l| l.split_whitespace().nth(1) == Some(encoder));
        if !has {
            return Err(Error::FfmpegNoEncoder {
                program: self.ffmpeg.clone(),
                encoder,
            });
        }
        Ok(())
    }
}

/// The rate as `ffmpeg` reads it: an integer where it is one (30), else its decimal value.
fn rate_arg(fps: f64) -> String {
    if fps.fract() == 0.0 {
        format!("{}", fps as u64)
    } else {
        format!("{fps}")
    }
}

/// The last `n` characters' worth of lines of `text`.
fn tail(text: &str, n: usize) -> String {
    let text = text.trim_end();
    if text.len() <= n {
        return text.to_owned();
    }
    let mut start = text.len() - n;
    while !text.is_char_boundary(start) {
        start += 1;
    }
    let cut = &text[start..];
    match cut.find('\n') {
        Some(i) => cut[i + 1..].to_owned(),
        None => cut.to_owned(),
    }
}

/// One `ffmpeg` process encoding `width` × `height` BGR frames into an MP4.
#[derive(Debug)]
pub struct FfmpegEncoder {
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: Option<JoinHandle<String>>,
    path: PathBuf,
    frame_bytes: usize,
}

impl FfmpegEncoder {
    /// Starts `ffmpeg` writing `path` (its directory created) at `fps`.
    pub fn start(
        encoding: &VideoEncoding,
        path: &Path,
        fps: f64,
        width: u32,
        height: u32,
    ) -> Result<Self> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|source| Error::Create {
                path: parent.to_owned(),
                source,
            })?;
        }
        let mut command = Command::new(&encoding.ffmpeg);
        command
            .args(["-hide_banner", "-loglevel", "error", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "bgr24"])
            .args(["-video_size", &format!("{width}x{height}")])
            .args(["-framerate", &rate_arg(fps)])
            .args(["-i", "pipe:0", "-an"])
            .args(encoding.output_args())
            .args(["-movflags", "+faststart"])
            .arg(path)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = command.spawn().map_err(|source| Error::FfmpegMissing {
            program: encoding.ffmpeg.clone(),
            source,
        })?;
        let stdin = child.stdin.take();
        // Drained on its own thread: a full stderr pipe would stall ffmpeg and so our writes.
        let stderr = child.stderr.take().map(|mut pipe| {
            std::thread::spawn(move || {
                let mut text = String::new();
                let _ = pipe.read_to_string(&mut text);
                text
            })
        });
        Ok(Self {
            child,
            stdin,
            stderr,
            path: path.to_owned(),
            frame_bytes: width as usize * height as usize * 3,
        })
    }

    /// Writes one frame: `bgr` holds `width` × `height` × 3 bytes, rows top to bottom.
    pub fn write(&mut self, bgr: &[u8]) -> Result<()> {
        if bgr.len() != self.frame_bytes {
            return Err(Error::FrameSize {
                path: self.path.clone(),
                bytes: bgr.len(),
                expected: self.frame_bytes,
            });
        }
        let Some(stdin) = self.stdin.as_mut() else {
            return Err(self.failure("its input is closed".into()));
        };
        if let Err(e) = stdin.write_all(bgr) {
            // ffmpeg stopped reading: it failed, and its stderr says why.
            self.stdin = None;
            let _ = self.child.wait();
            return Err(self.failure(format!("it stopped reading frames ({e})")));
        }
        Ok(())
    }

    /// Closes the input and waits for `ffmpeg` to finish the file.
    pub fn finish(mut self) -> Result<()> {
        drop(self.stdin.take());
        let status = self.child.wait().map_err(|source| Error::FfmpegWait {
            path: self.path.clone(),
            source,
        })?;
        if !status.success() {
            return Err(self.failure(format!("it exited with {status}")));
        }
        // Its stderr is read to the end (warnings are not errors).
        let _ = self.stderr.take().map(JoinHandle::join);
        Ok(())
    }

    /// The error of a failed `ffmpeg`, with the tail of what it printed.
    fn failure(&mut self, what: String) -> Error {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let stderr = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        Error::FfmpegFailed {
            path: self.path.clone(),
            what,
            stderr: tail(&stderr, 600),
        }
    }
}

impl Drop for FfmpegEncoder {
    fn drop(&mut self) {
        // An encoder left unfinished (an error elsewhere) must not outlive the export.
        if self.stdin.is_some() {
            drop(self.stdin.take());
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// What [`super::lerobot_with`] reports while it works.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LerobotProgress<'a> {
    /// The videos start: `frames` frames to encode over all `cameras`.
    Videos { frames: u64, cameras: usize },
    /// One more frame encoded.
    Frame,
    /// A camera's video is finished: its key, frames and size on disk.
    VideoDone {
        key: &'a str,
        frames: u64,
        bytes: u64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_lerobots() {
        let e = VideoEncoding::default();
        assert_eq!(
            e.output_args().join(" "),
            "-c:v libsvtav1 -pix_fmt yuv420p -g 2 -crf 30 -preset 12 -svtav1-params fast-decode=0"
        );
        assert_eq!(e.codec.stream_name(), "av1");
        let h264 = VideoEncoding {
            codec: "h264".parse().unwrap_or_else(|e| panic!("{e}")),
            g: Some(10),
            fast_decode: 1,
            ..VideoEncoding::default()
        };
        assert_eq!(
            h264.output_args().join(" "),
            "-c:v libx264 -pix_fmt yuv420p -g 10 -crf 30 -tune fastdecode"
        );
    }

    #[test]
    fn bad_options_are_refused_naming_them() {
        assert!("vp9".parse::<VideoCodec>().is_err());
        for bad in [
            VideoEncoding {
                g: Some(0),
                ..VideoEncoding::default()
            },
            VideoEncoding {
                crf: Some(99),
                ..VideoEncoding::default()
            },
            VideoEncoding {
                pix_fmt: "yuv420p -y".into(),
                ..VideoEncoding::default()
            },
            VideoEncoding {
                fast_decode: 3,
                ..VideoEncoding::default()
            },
        ] {
            let Err(e) = bad.validate() else {
                panic!("{bad:?} accepted");
            };
            assert!(e.to_string().contains("video"), "{e}");
        }
        assert!(VideoEncoding::default().validate().is_ok());
    }

    #[test]
    fn a_missing_ffmpeg_is_an_error_naming_it() {
        let e = VideoEncoding {
            ffmpeg: "/nonexistent/ffmpeg".into(),
            ..VideoEncoding::default()
        };
        let Err(err) = e.check_ffmpeg() else {
            panic!("a missing ffmpeg passed");
        };
        assert!(err.to_string().contains("/nonexistent/ffmpeg"), "{err}");
    }

    /// Needs the `ffmpeg` program (scripts/setup.sh installs it).
    #[test]
    fn a_failing_ffmpeg_is_an_error_quoting_its_stderr() {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let path = dir.path().join("v.mp4");
        let encoding = VideoEncoding {
            pix_fmt: "nosuchfmt".into(),
            ..VideoEncoding::default()
        };
        let mut encoder =
            FfmpegEncoder::start(&encoding, &path, 30.0, 64, 64).unwrap_or_else(|e| panic!("{e}"));
        let frame = vec![0u8; 64 * 64 * 3];
        let mut result = Ok(());
        for _ in 0..1000 {
            result = encoder.write(&frame);
            if result.is_err() {
                break;
            }
        }
        let result = result.and_then(|()| encoder.finish());
        let Err(e) = result else {
            panic!("an unknown pixel format encoded");
        };
        let text = e.to_string();
        assert!(
            text.contains("v.mp4") && text.contains("nosuchfmt"),
            "{text}"
        );
        // A frame of the wrong size is refused before it reaches ffmpeg.
        let mut encoder = FfmpegEncoder::start(&VideoEncoding::default(), &path, 30.0, 64, 64)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(encoder.write(&[0u8; 5]).is_err());
    }

    #[test]
    fn the_stderr_tail_keeps_whole_lines() {
        assert_eq!(tail("a\nbb\nccc\n", 5), "ccc");
        assert_eq!(tail("short", 50), "short");
    }
}
