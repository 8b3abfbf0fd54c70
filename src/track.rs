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
        // Spreadsheet exports often start with a UTF-8 byte order mark: it is not part of the first column.
        let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        let (times, rows) = match ext.as_str() {
            "jsonl" | "json" => parse_jsonl(path, text)?,
            "csv" => parse_csv(path, text)?,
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

/// The value at `key` as a number: absent (or JSON null) is `None`, any other type is an error naming the line.
fn number(
    path: &Path,
    line: usize,
    what: &str,
    v: Option<&serde_json::Value>,
) -> Result<Option<f64>, TrackError> {
    match v {
        None | Some(serde_json::Value::Null) => Ok(None),
        Some(x) => x
            .as_f64()
            .map(Some)
            .ok_or_else(|| invalid(path, format!("line {line}: `{what}` is not a number ({x})"))),
    }
}

fn parse_jsonl(path: &Path, text: &str) -> Result<(Vec<f64>, Vec<Row>), TrackError> {
    // Line numbers are 1-based file lines; blank lines are skipped.
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty());
    let (header_line, header): (usize, serde_json::Value) = lines
        .next()
        .and_then(|(n, l)| serde_json::from_str(l).ok().map(|v| (n, v)))
        .ok_or_else(|| invalid(path, "no JSON header line"))?;
    if header.get("format").and_then(|v| v.as_str()) != Some("adamesh-animation") {
        return Err(invalid(path, "not an adamesh-animation JSONL (bad header)"));
    }
    let fps = number(path, header_line, "fps", header.get("fps"))?.unwrap_or(FPS);
    let names: Vec<String> = match header.get("blendshape_names") {
        None => Vec::new(),
        Some(serde_json::Value::Array(a)) => a
            .iter()
            .map(|x| {
                x.as_str().map(str::to_string).ok_or_else(|| {
                    invalid(
                        path,
                        format!("line {header_line}: `blendshape_names` holds a non-string ({x})"),
                    )
                })
            })
            .collect::<Result<_, _>>()?,
        Some(x) => {
            return Err(invalid(
                path,
                format!("line {header_line}: `blendshape_names` is not an array ({x})"),
            ))
        }
    };
    let cols: Vec<usize> = arkit::NAMES
        .iter()
        .map(|n| names.iter().position(|m| m == n))
        .collect::<Option<_>>()
        .ok_or_else(|| invalid(path, "header lacks some of the 52 ARKit names"))?;
    let radians = header.get("head_units").and_then(|v| v.as_str()) == Some("radians");
    let (mut times, mut rows) = (Vec::new(), Vec::new());
    for (i, (line, text)) in lines.enumerate() {
        let v: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| invalid(path, format!("frame line {line}: {e}")))?;
        let bs = v
            .get("blendshapes")
            .and_then(|b| b.as_array())
            .ok_or_else(|| invalid(path, format!("frame line {line}: no blendshapes")))?;
        let mut row: Row = [0.0; arkit::COUNT + 3];
        for (k, &c) in cols.iter().enumerate() {
            row[k] = number(path, line, arkit::NAMES[k], bs.get(c))?.unwrap_or(0.0);
        }
        let head = match v.get("head") {
            None | Some(serde_json::Value::Null) => None,
            Some(h @ serde_json::Value::Object(_)) => Some(h),
            Some(x) => {
                return Err(invalid(
                    path,
                    format!("line {line}: `head` is not an object ({x})"),
                ))
            }
        };
        for (j, key) in ["pitch", "yaw", "roll"].iter().enumerate() {
            let a = number(path, line, key, head.and_then(|h| h.get(*key)))?.unwrap_or(0.0);
            row[arkit::COUNT + j] = if radians { a.to_degrees() } else { a };
        }
        times.push(number(path, line, "time", v.get("time"))?.unwrap_or(i as f64 / fps));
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

fn csv_error(path: &Path, e: &csv::Error) -> TrackError {
    match e.position() {
        Some(p) => invalid(path, format!("line {}: {e}", p.line())),
        None => invalid(path, e.to_string()),
    }
}

/// A LiveLink Face CSV (RFC 4180 quoting; fields are trimmed; blank lines are skipped).
fn parse_csv(path: &Path, text: &str) -> Result<(Vec<f64>, Vec<Row>), TrackError> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| csv_error(path, &e))?
        .iter()
        .map(str::to_string)
        .collect();
    if header.iter().all(String::is_empty) {
        return Err(invalid(path, "empty file"));
    }
    let col = |name: &str| header.iter().position(|h| h == name);
    let mut cols = Vec::with_capacity(arkit::COUNT);
    for i in 0..arkit::COUNT {
        let n = arkit::livelink_name(i).unwrap_or_default();
        cols.push(col(&n).ok_or_else(|| invalid(path, format!("LiveLink CSV lacks column {n}")))?);
    }
    let head_cols = [col("HeadPitch"), col("HeadYaw"), col("HeadRoll")];
    let tc = col("Timecode");
    let mut data: Vec<(u64, csv::StringRecord)> = Vec::new();
    for record in reader.records() {
        let r = record.map_err(|e| csv_error(path, &e))?;
        if r.iter().all(str::is_empty) {
            continue;
        }
        let line = r.position().map_or(0, csv::Position::line);
        data.push((line, r));
    }
    let num = |r: &csv::StringRecord, c: usize, line: u64| -> Result<f64, TrackError> {
        r.get(c)
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|v| v.is_finite())
            .ok_or_else(|| {
                invalid(
                    path,
                    format!(
                        "line {line}: column {} ({}) is not a number",
                        header[c],
                        c + 1
                    ),
                )
            })
    };
    let mut rows = Vec::with_capacity(data.len());
    for (line, r) in &data {
        let mut row: Row = [0.0; arkit::COUNT + 3];
        for (k, &c) in cols.iter().enumerate() {
            row[k] = num(r, c, *line)?;
        }
        for (j, c) in head_cols.iter().enumerate() {
            if let Some(c) = *c {
                row[arkit::COUNT + j] = num(r, c, *line)?.to_degrees();
            }
        }
        rows.push(row);
    }
    // Frame rate: from the largest timecode frame field (+1), snapped to 24/25/30/50/60 like the toolkit.
    let tcs: Option<Vec<&str>> =
        tc.map(|c| data.iter().map(|(_, r)| r.get(c).unwrap_or("")).collect());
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

    /// A LiveLink Face CSV: 120 frames at 60 fps, weights 0.5, yaw ramping 0.01 rad per frame.
    fn livelink_csv() -> String {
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
            s.push_str(&format!(",{},0,0\n", f as f64 * 0.01));
        }
        s
    }

    fn read_text(name: &str, text: &str) -> Result<Track, TrackError> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        Track::read(&p)
    }

    #[test]
    fn csv_at_60_fps_resamples_to_25() {
        let t = read_text("t.csv", &livelink_csv()).unwrap();
        assert_eq!(t.len(), 50); // 119/60 s -> floor(1.983 * 25) + 1
        let yaw_at_1s = t.head[25].yaw as f64;
        assert!(
            (yaw_at_1s - (0.6f64).to_degrees()).abs() < 1e-3,
            "{yaw_at_1s}"
        );
        assert!(t.weights.iter().all(|w| (w[0] - 0.5).abs() < 1e-6));
    }

    #[test]
    fn csv_with_a_byte_order_mark_reads_the_same() {
        // Without the BOM stripped, the first column would be "\u{feff}Timecode": no timecodes, 60 fps assumed.
        let plain = read_text("t.csv", &livelink_csv()).unwrap();
        let bom = read_text("t.csv", &format!("\u{feff}{}", livelink_csv())).unwrap();
        assert_eq!(plain, bom);
        // A 30 fps recording (frame field 0..29): a wrong 60 fps guess would halve its duration.
        let thirty: String = livelink_csv()
            .lines()
            .enumerate()
            .filter(|(i, _)| *i == 0 || *i <= 60)
            .map(|(i, l)| {
                if i == 0 {
                    format!("{l}\n")
                } else {
                    let f = i - 1;
                    let rest = l.split_once(',').unwrap().1;
                    format!("00:00:{:02}:{:02}.000,{rest}\n", f / 30, f % 30)
                }
            })
            .collect();
        let a = read_text("t.csv", &thirty).unwrap();
        let b = read_text("t.csv", &format!("\u{feff}{thirty}")).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), 50); // 59 / 30 s -> floor(1.967 * 25) + 1
    }

    #[test]
    fn csv_quoted_fields_are_unquoted() {
        let quoted: String = livelink_csv()
            .lines()
            .map(|l| {
                let fields: Vec<String> = l.split(',').map(|f| format!("\"{f}\"")).collect();
                fields.join(",") + "\n"
            })
            .collect();
        let a = read_text("t.csv", &livelink_csv()).unwrap();
        assert_eq!(read_text("t.csv", &quoted).unwrap(), a);
        // A quoted field may hold the separator (here an extra column the reader ignores).
        let extra: String = livelink_csv()
            .lines()
            .enumerate()
            .map(|(i, l)| {
                let x = if i == 0 {
                    "\"Note, free text\""
                } else {
                    "\"a, b\""
                };
                format!("{l},{x}\n")
            })
            .collect();
        assert_eq!(read_text("t.csv", &extra).unwrap(), a);
    }

    #[test]
    fn csv_errors_name_the_file_line_and_column() {
        let mut lines: Vec<String> = livelink_csv().lines().map(str::to_string).collect();
        lines[3] = lines[3].replacen(",0.5", ",oops", 1);
        let e = read_text("bad.csv", &(lines.join("\n") + "\n"))
            .unwrap_err()
            .to_string();
        let col = arkit::livelink_name(0).unwrap();
        assert!(e.contains("bad.csv"), "{e}");
        assert!(e.contains("line 4"), "{e}");
        assert!(e.contains(&format!("column {col} (3)")), "{e}");
        let e = read_text("q.csv", &(livelink_csv() + "\"unterminated\n"))
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(e.contains("q.csv") && e.contains("line 122"), "{e}");
    }

    #[test]
    fn jsonl_fields_of_the_wrong_type_are_errors_naming_the_line() {
        let names: Vec<String> = arkit::NAMES.iter().map(|n| format!("\"{n}\"")).collect();
        let header = format!(
            "{{\"format\":\"adamesh-animation\",\"fps\":25,\"blendshape_names\":[{}]}}",
            names.join(",")
        );
        let zeros = vec!["0"; arkit::COUNT].join(",");
        let frame = |t: &str, yaw: &str| {
            format!("{{\"time\":{t},\"blendshapes\":[{zeros}],\"head\":{{\"yaw\":{yaw}}}}}")
        };
        let good = format!("{header}\n{}\n\n{}\n", frame("0", "1"), frame("0.04", "2"));
        let t = read_text("a.jsonl", &good).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.head[1].yaw, 2.0);
        let bad = format!(
            "{header}\n{}\n\n{}\n",
            frame("0", "1"),
            frame("0.04", "\"2\"")
        );
        let e = read_text("a.jsonl", &bad).unwrap_err().to_string();
        assert!(e.contains("line 4") && e.contains("yaw"), "{e}");
        let bad = format!(
            "{header}\n{}\n{}\n",
            frame("\"0\"", "1"),
            frame("0.04", "2")
        );
        let e = read_text("a.jsonl", &bad).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("time"), "{e}");
        let bad = good.replacen("[0,", "[true,", 1);
        let e = read_text("a.jsonl", &bad).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains(arkit::NAMES[0]), "{e}");
        let bad = good.replacen("\"fps\":25", "\"fps\":\"25\"", 1);
        let e = read_text("a.jsonl", &bad).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("fps"), "{e}");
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
