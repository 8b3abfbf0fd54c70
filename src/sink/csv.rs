//! CSV in the LiveLink Face recording layout: `Timecode,BlendShapeCount,<52 ARKit names>,HeadYaw,HeadPitch,
//! HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll` (61 values per row).
//! Blendshape columns use LiveLink's UpperCamelCase names; head angles are written in radians; eye rotations
//! are 0 (the model does not predict gaze). Timecode is `HH:MM:SS:FF.mmm` at the output frame rate, from the
//! integer frame index ([`timecode`]).

use super::FrameSink;
use crate::arkit;
use crate::error::SinkError;
use crate::frame::OutputFrame;
use std::path::Path;

pub struct LiveLinkCsvSink {
    out: super::AtomicOut,
    fps: f64,
}

pub fn header() -> String {
    let mut cols = vec!["Timecode".to_string(), "BlendShapeCount".to_string()];
    cols.extend((0..arkit::COUNT).filter_map(arkit::livelink_name));
    for c in [
        "HeadYaw",
        "HeadPitch",
        "HeadRoll",
        "LeftEyeYaw",
        "LeftEyePitch",
        "LeftEyeRoll",
        "RightEyeYaw",
        "RightEyePitch",
        "RightEyeRoll",
    ] {
        cols.push(c.to_string());
    }
    cols.join(",")
}

/// The timecode of frame `index` at `fps`, computed from the integer frame index (never by rounding seconds,
/// so consecutive frames never share a timecode): the rate in thousandths of a frame per second `r`, the
/// second is `index * 1000 / r` and the rest `index * 1000 mod r` is the frame within it in thousandths,
/// written as `FF.mmm` (`.000` at whole rates).
pub fn timecode(index: u64, fps: f64) -> String {
    let rate_milli = ((fps * 1000.0).round() as u128).max(1);
    let at = u128::from(index) * 1000;
    let whole = at / rate_milli;
    let rest = at % rate_milli;
    let (h, m, s) = (whole / 3600, (whole / 60) % 60, whole % 60);
    let (ff, ms) = (rest / 1000, rest % 1000);
    format!("{h:02}:{m:02}:{s:02}:{ff:02}.{ms:03}")
}

impl LiveLinkCsvSink {
    pub fn create(path: &Path, fps: f64) -> Result<Self, SinkError> {
        let mut out = super::AtomicOut::create(path)?;
        out.line(&header())?;
        Ok(Self { out, fps })
    }
}

impl FrameSink for LiveLinkCsvSink {
    fn write(&mut self, f: &OutputFrame) -> Result<(), SinkError> {
        let mut row = String::with_capacity(600);
        row.push_str(&timecode(f.index, self.fps));
        row.push_str(",61");
        for w in f.face.weights.iter() {
            row.push_str(&format!(",{w:.6}"));
        }
        let h = f.face.head;
        for a in [h.yaw, h.pitch, h.roll] {
            row.push_str(&format!(",{:.6}", a.to_radians()));
        }
        row.push_str(",0,0,0,0,0,0");
        self.out.line(&row)
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        self.out.commit()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FaceState;

    #[test]
    fn header_has_61_values_and_livelink_names() {
        let h = header();
        let cols: Vec<&str> = h.split(',').collect();
        assert_eq!(cols.len(), 2 + 61);
        assert_eq!(cols[2], "EyeBlinkLeft");
        assert!(cols.contains(&"JawOpen"));
        assert_eq!(cols[2 + 52], "HeadYaw");
    }

    #[test]
    fn rows_match_header_and_timecode() {
        assert_eq!(timecode(0, 25.0), "00:00:00:00.000");
        assert_eq!(timecode(26, 25.0), "00:00:01:01.000");
        assert_eq!(timecode(25 * 3661, 25.0), "01:01:01:00.000");
        assert_eq!(timecode(24, 25.0), "00:00:00:24.000");
        // 29.97 fps: frame 30 is 0.03 frames into second 1.
        assert_eq!(timecode(30, 29.97), "00:00:01:00.030");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.csv");
        let mut s = LiveLinkCsvSink::create(&p, 25.0).unwrap();
        s.write(&OutputFrame {
            index: 3,
            time: 0.12,
            face: FaceState::NEUTRAL,
            latency: None,
        })
        .unwrap();
        s.finish().unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0].split(',').count(), lines[1].split(',').count());
    }

    #[test]
    fn consecutive_frames_never_share_a_timecode() {
        for fps in [25.0, 30.0, 29.97, 50.0, 59.94, 60.0, 24.0, 23.976] {
            let mut last = String::new();
            for i in 0..20_000u64 {
                let t = timecode(i, fps);
                assert!(t > last, "{fps} fps frame {i}: {t} after {last}");
                last = t;
            }
        }
    }
}
