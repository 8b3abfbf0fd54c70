//! CSV in the LiveLink Face recording layout: `Timecode,BlendShapeCount,<52 ARKit names>,HeadYaw,HeadPitch,
//! HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll` (61 values per row).
//! Blendshape columns use LiveLink's UpperCamelCase names; head angles are written in radians; eye rotations
//! are 0 (the model does not predict gaze). Timecode is `HH:MM:SS:FF.mmm` at the output frame rate.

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

fn timecode(index: u64, fps: f64) -> String {
    let secs = index as f64 / fps;
    let whole = secs.floor() as u64;
    let (h, m, s) = (whole / 3600, (whole / 60) % 60, whole % 60);
    let frac = secs - whole as f64;
    let ff = (frac * fps).floor() as u64;
    let ms = ((frac * fps - ff as f64) * 1000.0).round() as u64 % 1000;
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
}
