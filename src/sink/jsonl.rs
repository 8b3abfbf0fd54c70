//! JSON Lines: a header line, then one object per frame.
//!
//! ```text
//! {"format":"adamesh-animation","version":1,"fps":25.0,"blendshape_names":[...52 ARKit names...],"head_units":"degrees"}
//! {"frame":0,"time":0.0,"blendshapes":[...52...],"head":{"pitch":0.0,"yaw":0.0,"roll":0.0},"latency_ms":null}
//! ```

use super::{io_err, AtomicOut, FrameSink};
use crate::arkit;
use crate::error::SinkError;
use crate::frame::{FaceState, HeadPose, OutputFrame};
use std::io::BufRead;
use std::path::Path;

pub struct JsonlSink {
    out: AtomicOut,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Header {
    format: String,
    version: u32,
    fps: f64,
    blendshape_names: Vec<String>,
    head_units: String,
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Line {
    frame: u64,
    time: f64,
    blendshapes: Vec<f32>,
    head: HeadPose,
    latency_ms: Option<f64>,
}

impl JsonlSink {
    pub fn create(path: &Path, fps: f64) -> Result<Self, SinkError> {
        let mut out = AtomicOut::create(path)?;
        let header = Header {
            format: "adamesh-animation".into(),
            version: 1,
            fps,
            blendshape_names: arkit::NAMES.iter().map(|s| s.to_string()).collect(),
            head_units: "degrees".into(),
        };
        let text = serde_json::to_string(&header).map_err(|e| SinkError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(e),
        })?;
        out.line(&text)?;
        Ok(Self { out })
    }
}

impl FrameSink for JsonlSink {
    fn write(&mut self, f: &OutputFrame) -> Result<(), SinkError> {
        let line = Line {
            frame: f.index,
            time: f.time,
            blendshapes: f.face.weights.to_vec(),
            head: f.face.head,
            latency_ms: f.latency.map(|l| l * 1e3),
        };
        let text = serde_json::to_string(&line).map_err(|e| SinkError::Io {
            path: self.out.path().to_path_buf(),
            source: std::io::Error::other(e),
        })?;
        self.out.line(&text)
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        self.out.commit()
    }
}

/// Reads a JSONL animation back (tests, tools): (fps, frames).
pub fn read_jsonl(path: &Path) -> Result<(f64, Vec<OutputFrame>), SinkError> {
    let f = std::fs::File::open(path).map_err(io_err(path))?;
    let bad = |msg: String| SinkError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, msg),
    };
    let mut lines = std::io::BufReader::new(f).lines();
    let header: Header = match lines.next() {
        Some(l) => {
            serde_json::from_str(&l.map_err(io_err(path))?).map_err(|e| bad(e.to_string()))?
        }
        None => return Err(bad("empty file".into())),
    };
    if header.blendshape_names.len() != arkit::COUNT {
        return Err(bad("header does not list 52 blendshapes".into()));
    }
    let mut frames = Vec::new();
    for l in lines {
        let l = l.map_err(io_err(path))?;
        let line: Line = serde_json::from_str(&l).map_err(|e| bad(e.to_string()))?;
        let mut weights = [0.0; arkit::COUNT];
        if line.blendshapes.len() != arkit::COUNT {
            return Err(bad(format!(
                "frame {} has {} weights",
                line.frame,
                line.blendshapes.len()
            )));
        }
        weights.copy_from_slice(&line.blendshapes);
        frames.push(OutputFrame {
            index: line.frame,
            time: line.time,
            face: FaceState {
                weights,
                head: line.head,
            },
            latency: line.latency_ms.map(|m| m / 1e3),
        });
    }
    Ok((header.fps, frames))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_appears_only_when_finished_and_devices_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.jsonl");
        std::fs::write(&p, "previous run\n").unwrap();
        let frame = OutputFrame {
            index: 0,
            time: 0.0,
            face: FaceState::NEUTRAL,
            latency: None,
        };
        {
            let mut s = JsonlSink::create(&p, 25.0).unwrap();
            s.write(&frame).unwrap();
            // dropped without finish: a failed or interrupted run
        }
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "previous run\n");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        let mut s = JsonlSink::create(&p, 25.0).unwrap();
        s.write(&frame).unwrap();
        s.finish().unwrap();
        assert_eq!(read_jsonl(&p).unwrap().1.len(), 1);
        #[cfg(unix)]
        {
            let e = JsonlSink::create(Path::new("/dev/full"), 25.0)
                .err()
                .unwrap();
            assert!(crate::error::chain(&e).contains("character device"), "{e}");
            let e = super::super::csv::LiveLinkCsvSink::create(Path::new("/dev/full"), 25.0)
                .err()
                .unwrap();
            assert!(crate::error::chain(&e).contains("character device"), "{e}");
        }
    }

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.jsonl");
        let mut s = JsonlSink::create(&p, 25.0).unwrap();
        let mut face = FaceState::NEUTRAL;
        face.weights[arkit::idx::JAW_OPEN] = 0.5;
        face.head.yaw = 12.5;
        for i in 0..3 {
            s.write(&OutputFrame {
                index: i,
                time: i as f64 / 25.0,
                face,
                latency: if i == 1 { None } else { Some(0.05) },
            })
            .unwrap();
        }
        s.finish().unwrap();
        let (fps, frames) = read_jsonl(&p).unwrap();
        assert_eq!(fps, 25.0);
        assert_eq!(frames.len(), 3);
        assert_eq!(frames[2].face, face);
        assert_eq!(frames[1].latency, None);
    }
}
