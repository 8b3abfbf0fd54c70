//! Reference face tracks for profiles: the project's JSONL (`adamesh render -o x.jsonl`, head in degrees) or a
//! LiveLink Face CSV (`Timecode`, UpperCamelCase ARKit columns, `HeadYaw`/`HeadPitch`/`HeadRoll` in radians),
//! resampled linearly onto a 25 fps grid from the first sample, as the toolkit's `read_track` does.

use crate::arkit;
use crate::frame::HeadPose;
use std::path::{Path, PathBuf};

/// Tracks are resampled onto the model frame rate.
pub use crate::frame::FPS;

#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error("cannot read track {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("track {path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

/// A face track at 25 fps.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    pub weights: Vec<[f32; arkit::COUNT]>,
    pub head: Vec<HeadPose>,
}

fn invalid(path: &Path, reason: impl Into<String>) -> TrackError {
    TrackError::Invalid {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

impl Track {
    pub fn read(path: &Path) -> Result<Track, TrackError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrackError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        let (times, rows) = match ext.as_str() {
            "jsonl" | "json" => parse_jsonl(path, &text)?,
            "csv" => parse_csv(path, &text)?,
            _ => {
                return Err(invalid(
                    path,
                    "unknown format (use a LiveLink Face .csv or the project's .jsonl)",
                ))
            }
        };
        if rows.len() < 2 {
            return Err(invalid(path, "fewer than 2 frames"));
        }
        Ok(resample(&times, &rows))
    }

    pub fn len(&self) -> usize {
        self.head.len()
    }

    pub fn is_empty(&self) -> bool {
        self.head.is_empty()
    }
}

/// One sample: 52 weights then pitch, yaw, roll in degrees.
type Row = [f64; arkit::COUNT + 3];

fn parse_jsonl(path: &Path, text: &str) -> Result<(Vec<f64>, Vec<Row>), TrackError> {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: serde_json::Value = lines
        .next()
        .and_then(|l| serde_json::from_str(l).ok())
        .ok_or_else(|| invalid(path, "no JSON header line"))?;
    if header.get("format").and_then(|v| v.as_str()) != Some("adamesh-animation") {
        return Err(invalid(path, "not an adamesh-animation JSONL (bad header)"));
    }
    let fps = header.get("fps").and_then(|v| v.as_f64()).unwrap_or(FPS);
    let names: Vec<String> = header
        .get("blendshape_names")
        .and_then(|v| v.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|x| x.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    let cols: Vec<usize> = arkit::NAMES
        .iter()
        .map(|n| names.iter().position(|m| m == n))
        .collect::<Option<_>>()
        .ok_or_else(|| invalid(path, "header lacks some of the 52 ARKit names"))?;
    let radians = header.get("head_units").and_then(|v| v.as_str()) == Some("radians");
    let (mut times, mut rows) = (Vec::new(), Vec::new());
    for (i, line) in lines.enumerate() {
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| invalid(path, format!("frame line {}: {e}", i + 2)))?;
        let bs = v
            .get("blendshapes")
            .and_then(|b| b.as_array())
            .ok_or_else(|| invalid(path, format!("frame line {}: no blendshapes", i + 2)))?;
        let mut row: Row = [0.0; arkit::COUNT + 3];
        for (k, &c) in cols.iter().enumerate() {
            row[k] = bs.get(c).and_then(|x| x.as_f64()).unwrap_or(0.0);
        }
        let head = v.get("head");
        for (j, key) in ["pitch", "yaw", "roll"].iter().enumerate() {
            let a = head
                .and_then(|h| h.get(*key))
                .and_then(|x| x.as_f64())
                .unwrap_or(0.0);
            row[arkit::COUNT + j] = if radians { a.to_degrees() } else { a };
        }
        times.push(
            v.get("time")
                .and_then(|t| t.as_f64())
                .unwrap_or(i as f64 / fps),
        );
        rows.push(row);
    }
    Ok((times, rows))
}

fn timecode_seconds(tc: &str, fps: f64) -> Option<f64> {
    let p: Vec<&str> = tc.trim().split(':').collect();
    if p.len() != 4 {
        return None;
    }
    let h: f64 = p[0].parse().ok()?;
    let m: f64 = p[1].parse().ok()?;
    let s: f64 = p[2].parse().ok()?;
    let f: f64 = p[3].parse().ok()?;
    Some(h * 3600.0 + m * 60.0 + s + f / fps)
}

fn parse_csv(path: &Path, text: &str) -> Result<(Vec<f64>, Vec<Row>), TrackError> {
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .ok_or_else(|| invalid(path, "empty file"))?
        .split(',')
        .map(|h| h.trim().to_string())
        .collect();
    let col = |name: &str| header.iter().position(|h| h == name);
    let mut cols = Vec::with_capacity(arkit::COUNT);
    for i in 0..arkit::COUNT {
        let n = arkit::livelink_name(i).unwrap_or_default();
        cols.push(col(&n).ok_or_else(|| invalid(path, format!("LiveLink CSV lacks column {n}")))?);
    }
    let head_cols = [col("HeadPitch"), col("HeadYaw"), col("HeadRoll")];
    let tc = col("Timecode");
    let data: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let num = |r: &[&str], c: usize, line: usize| -> Result<f64, TrackError> {
        r.get(c)
            .and_then(|v| v.trim().parse::<f64>().ok())
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                invalid(
                    path,
                    format!("line {line}: column {} is not a number", header[c]),
                )
            })
    };
    let mut rows = Vec::with_capacity(data.len());
    for (i, r) in data.iter().enumerate() {
        let mut row: Row = [0.0; arkit::COUNT + 3];
        for (k, &c) in cols.iter().enumerate() {
            row[k] = num(r, c, i + 2)?;
        }
        for (j, c) in head_cols.iter().enumerate() {
            if let Some(c) = *c {
                row[arkit::COUNT + j] = num(r, c, i + 2)?.to_degrees();
            }
        }
        rows.push(row);
    }
    // Frame rate: from the largest timecode frame field (+1), snapped to 24/25/30/50/60 like the toolkit.
    let tcs: Option<Vec<&str>> = tc.map(|c| {
        data.iter()
            .map(|r| r.get(c).copied().unwrap_or(""))
            .collect()
    });
    let fps = tcs
        .as_ref()
        .and_then(|t| {
            t.iter()
                .filter_map(|s| {
                    s.split(':')
                        .nth(3)
                        .and_then(|f| f.trim().parse::<f64>().ok())
                })
                .map(|f| f.floor() as i64)
                .max()
        })
        .map(|top| {
            let top = (top + 1) as f64;
            [24.0, 25.0, 30.0, 50.0, 60.0]
                .into_iter()
                .min_by(|a: &f64, b: &f64| (a - top).abs().total_cmp(&(b - top).abs()))
                .unwrap_or(60.0)
        })
        .unwrap_or(60.0);
    let mut times: Vec<f64> = match &tcs {
        Some(t) => t
            .iter()
            .map(|s| timecode_seconds(s, fps).unwrap_or(f64::NAN))
            .collect(),
        None => (0..rows.len()).map(|i| i as f64 / fps).collect(),
    };
    if times.iter().any(|t| !t.is_finite()) || times.windows(2).any(|w| w[1] <= w[0]) {
        times = (0..rows.len()).map(|i| i as f64 / fps).collect();
    }
    Ok((times, rows))
}

/// Linear interpolation onto t0 + n / 25 (the toolkit's `resample`), weights clamped to [0, 1].
fn resample(times: &[f64], rows: &[Row]) -> Track {
    let t0 = times[0];
    let n = ((times[times.len() - 1] - t0) * FPS + 1e-6)
        .floor()
        .max(0.0) as usize
        + 1;
    let mut out = Track {
        weights: Vec::with_capacity(n),
        head: Vec::with_capacity(n),
    };
    let mut j = 0usize;
    for i in 0..n {
        let t = t0 + i as f64 / FPS;
        while j + 1 < times.len() - 1 && times[j + 1] <= t {
            j += 1;
        }
        let (ta, tb) = (times[j], times[(j + 1).min(times.len() - 1)]);
        let a = if tb > ta {
            ((t - ta) / (tb - ta)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (ra, rb) = (&rows[j], &rows[(j + 1).min(rows.len() - 1)]);
        let v = |k: usize| ra[k] + (rb[k] - ra[k]) * a;
        let mut w = [0.0f32; arkit::COUNT];
        for (k, x) in w.iter_mut().enumerate() {
            *x = v(k).clamp(0.0, 1.0) as f32;
        }
        out.weights.push(w);
        out.head.push(HeadPose {
            pitch: v(arkit::COUNT) as f32,
            yaw: v(arkit::COUNT + 1) as f32,
            roll: v(arkit::COUNT + 2) as f32,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_at_60_fps_resamples_to_25() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        let mut s = String::from("Timecode,BlendShapeCount");
        for i in 0..arkit::COUNT {
            s.push(',');
            s.push_str(&arkit::livelink_name(i).unwrap());
        }
        s.push_str(",HeadYaw,HeadPitch,HeadRoll\n");
        for f in 0..120 {
            let t = f as f64 / 60.0;
            let (whole, ff) = (t.floor() as u64, (t - t.floor()) * 60.0);
            s.push_str(&format!("00:00:{whole:02}:{ff:06.3},61"));
            for _ in 0..arkit::COUNT {
                s.push_str(",0.5");
            }
            // Yaw ramps 0.01 rad per 60 fps frame.
            s.push_str(&format!(",{},0,0\n", f as f64 * 0.01));
        }
        std::fs::write(&p, s).unwrap();
        let t = Track::read(&p).unwrap();
        assert_eq!(t.len(), 50); // 119/60 s -> floor(1.983 * 25) + 1
        let yaw_at_1s = t.head[25].yaw as f64;
        assert!(
            (yaw_at_1s - (0.6f64).to_degrees()).abs() < 1e-3,
            "{yaw_at_1s}"
        );
        assert!(t.weights.iter().all(|w| (w[0] - 0.5).abs() < 1e-6));
    }

    #[test]
    fn bad_tracks_are_clear_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.csv");
        std::fs::write(&p, "Timecode,JawOpen\n00:00:00:00.000,0.1\n").unwrap();
        assert!(Track::read(&p)
            .unwrap_err()
            .to_string()
            .contains("lacks column"));
        let q = dir.path().join("t.txt");
        std::fs::write(&q, "x").unwrap();
        assert!(Track::read(&q)
            .unwrap_err()
            .to_string()
            .contains("unknown format"));
        let r = dir.path().join("t.jsonl");
        std::fs::write(&r, "{\"format\":\"other\"}\n").unwrap();
        assert!(Track::read(&r).is_err());
    }
}
