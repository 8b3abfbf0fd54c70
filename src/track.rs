//! Reference face tracks for profiles: the project's JSONL (`adamesh render -o x.jsonl`, head in degrees) or a
//! LiveLink Face CSV (`Timecode`, UpperCamelCase ARKit columns, `HeadYaw`/`HeadPitch`/`HeadRoll` in radians),
//! resampled linearly onto a 25 fps grid from the first sample, as the toolkit's `read_track` does.
//!
//! Everything in the file is checked before it sizes anything: the file is a regular file of at most
//! [`MAX_TRACK_BYTES`], it holds at most [`MAX_TRACK_SAMPLES`] samples spanning at most [`MAX_TRACK_SECONDS`],
//! times are finite and non-decreasing, blendshape weights lie in [`WEIGHT_RANGE`] and head angles are finite
//! and within ±[`MAX_HEAD_DEGREES`]. A value outside these is an error naming the file, the line and the column
//! (CSV) or field (JSONL); nothing is silently replaced.
//!
//! Required: in a CSV every one of the 52 face columns and the three head columns (LiveLink Face writes
//! `HeadYaw`, `HeadPitch`, `HeadRoll` in every recording, zeros when head tracking is off; a CSV without them is
//! not a LiveLink Face recording, and a head pose of zero would silently make a still-head style); in a JSONL
//! frame all 52 weights. Optional: the CSV `Timecode` column (without it, or when its timecodes do not strictly
//! increase, samples are taken as evenly spaced at the inferred rate, as the toolkit does; the latter with a
//! warning), a JSONL frame's `time` (then `index / fps`) and its `head` object or any of its angles (0).

use crate::arkit;
use crate::frame::HeadPose;
use crate::safe_io::{self, SafeIoError};
use std::path::{Path, PathBuf};

/// Tracks are resampled onto the model frame rate.
pub use crate::frame::FPS;

/// The longest track accepted: 10 minutes (a profile needs about 10 s of reference).
pub const MAX_TRACK_SECONDS: f64 = 600.0;
/// The most samples a track file may hold: [`MAX_TRACK_SECONDS`] at 120 samples a second (LiveLink Face
/// records at up to 60).
pub const MAX_TRACK_SAMPLES: usize = 72_000;
/// The largest track file read: 64 MiB (10 minutes of LiveLink Face CSV at 60 fps is about 18 MB).
pub const MAX_TRACK_BYTES: u64 = 64 << 20;
/// Blendshape weights accepted in a file: ARKit's [0, 1] with a margin of 0.05 for trackers' overshoot
/// (resampled weights are then clamped to [0, 1]).
pub const WEIGHT_RANGE: (f64, f64) = (-0.05, 1.05);
/// The largest head angle accepted, in degrees (after converting radians).
pub const MAX_HEAD_DEGREES: f64 = 180.0;

#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error("cannot read track: {0}")]
    Io(#[from] SafeIoError),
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
        let text = safe_io::read_regular_text(path, MAX_TRACK_BYTES)?;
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

/// `Err` (the reason) unless `w` is an accepted blendshape weight.
fn check_weight(w: f64) -> Result<f64, String> {
    let (lo, hi) = WEIGHT_RANGE;
    if w.is_finite() && (lo..=hi).contains(&w) {
        Ok(w)
    } else {
        Err(format!(
            "is {w}, outside the accepted blendshape weight range [{lo}, {hi}]"
        ))
    }
}

/// `Err` (the reason) unless `deg` is an accepted head angle in degrees.
fn check_angle(deg: f64) -> Result<f64, String> {
    // A small tolerance: ±π radians converted to degrees may round just past 180.
    if deg.is_finite() && deg.abs() <= MAX_HEAD_DEGREES + 1e-9 {
        Ok(deg)
    } else {
        Err(format!(
            "is {deg}°, outside the accepted head angle range ±{MAX_HEAD_DEGREES}°"
        ))
    }
}

/// Checks the sample count and the span of the times so far, as samples are read (before they size anything).
fn check_span(
    path: &Path,
    line: impl std::fmt::Display,
    what: &str,
    t0: f64,
    t: f64,
    samples: usize,
) -> Result<(), TrackError> {
    if samples > MAX_TRACK_SAMPLES {
        return Err(invalid(
            path,
            format!("line {line}: more than {MAX_TRACK_SAMPLES} samples (the limit for {MAX_TRACK_SECONDS} s)"),
        ));
    }
    if t - t0 > MAX_TRACK_SECONDS {
        return Err(invalid(
            path,
            format!(
                "line {line}: {what} {t} s is {:.0} s after the first sample; a track may span at most {MAX_TRACK_SECONDS} s",
                t - t0
            ),
        ));
    }
    Ok(())
}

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
    if !(fps.is_finite() && fps > 0.0) {
        return Err(invalid(
            path,
            format!("line {header_line}: `fps` is {fps} (must be a positive number)"),
        ));
    }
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
    let (mut times, mut rows) = (Vec::new(), Vec::<Row>::new());
    for (i, (line, text)) in lines.enumerate() {
        let v: serde_json::Value = serde_json::from_str(text)
            .map_err(|e| invalid(path, format!("frame line {line}: {e}")))?;
        let bs = v
            .get("blendshapes")
            .and_then(|b| b.as_array())
            .ok_or_else(|| invalid(path, format!("frame line {line}: no blendshapes")))?;
        let mut row: Row = [0.0; arkit::COUNT + 3];
        for (k, &c) in cols.iter().enumerate() {
            let name = arkit::NAMES[k];
            let w = number(path, line, name, bs.get(c))?.ok_or_else(|| {
                invalid(
                    path,
                    format!(
                        "line {line}: `blendshapes` has no number for {name} (index {c} of {})",
                        bs.len()
                    ),
                )
            })?;
            row[k] = check_weight(w)
                .map_err(|r| invalid(path, format!("line {line}: `blendshapes` {name} {r}")))?;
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
            let deg = if radians { a.to_degrees() } else { a };
            row[arkit::COUNT + j] = check_angle(deg)
                .map_err(|r| invalid(path, format!("line {line}: `head` {key} {r}")))?;
        }
        let t = number(path, line, "time", v.get("time"))?.unwrap_or(i as f64 / fps);
        if !t.is_finite() {
            return Err(invalid(path, format!("line {line}: `time` is {t}")));
        }
        if let Some(&prev) = times.last() {
            if t < prev {
                return Err(invalid(
                    path,
                    format!("line {line}: `time` {t} is before the previous frame's {prev} (times must not decrease)"),
                ));
            }
        }
        check_span(
            path,
            line,
            "`time`",
            times.first().copied().unwrap_or(t),
            t,
            rows.len() + 1,
        )?;
        times.push(t);
        rows.push(row);
    }
    Ok((times, rows))
}

/// `HH:MM:SS:FF[.fff]` -> seconds: whole hours, minutes and seconds, a finite non-negative frame field.
fn timecode_seconds(tc: &str, fps: f64) -> Option<f64> {
    let p: Vec<&str> = tc.trim().split(':').collect();
    if p.len() != 4 {
        return None;
    }
    let h: u32 = p[0].parse().ok()?;
    let m: u32 = p[1].parse().ok()?;
    let s: u32 = p[2].parse().ok()?;
    let f = frame_field(p[3])?;
    let t = f64::from(h) * 3600.0 + f64::from(m) * 60.0 + f64::from(s) + f / fps;
    t.is_finite().then_some(t)
}

/// A timecode's frame field (`FF` or `FF.fff`): finite and non-negative.
fn frame_field(f: &str) -> Option<f64> {
    f.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v >= 0.0)
}

fn csv_error(path: &Path, e: &csv::Error) -> TrackError {
    match e.position() {
        Some(p) => invalid(path, format!("line {}: {e}", p.line())),
        None => invalid(path, e.to_string()),
    }
}

/// The LiveLink Face head columns, in the order of a [`Row`]'s head part (pitch, yaw, roll).
const HEAD_COLUMNS: [&str; 3] = ["HeadPitch", "HeadYaw", "HeadRoll"];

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
    let face_names: Vec<String> = (0..arkit::COUNT)
        .map(|i| arkit::livelink_name(i).unwrap_or_default())
        .collect();
    let missing: Vec<&str> = face_names
        .iter()
        .map(String::as_str)
        .chain(HEAD_COLUMNS)
        .filter(|n| col(n).is_none())
        .collect();
    if !missing.is_empty() {
        let shown = missing
            .iter()
            .take(8)
            .copied()
            .collect::<Vec<_>>()
            .join(", ");
        let more = match missing.len() {
            n if n > 8 => format!(" and {} more", n - 8),
            _ => String::new(),
        };
        return Err(invalid(
            path,
            format!(
                "LiveLink CSV lacks column{} {shown}{more} (a LiveLink Face recording has the 52 face columns and HeadYaw, HeadPitch, HeadRoll)",
                if missing.len() == 1 { "" } else { "s" }
            ),
        ));
    }
    let cols: Vec<usize> = face_names.iter().filter_map(|n| col(n)).collect();
    let head_cols: Vec<usize> = HEAD_COLUMNS.iter().filter_map(|n| col(n)).collect();
    let tc = col("Timecode");
    let mut data: Vec<(u64, csv::StringRecord)> = Vec::new();
    for record in reader.records() {
        let r = record.map_err(|e| csv_error(path, &e))?;
        if r.iter().all(str::is_empty) {
            continue;
        }
        let line = r.position().map_or(0, csv::Position::line);
        if data.len() >= MAX_TRACK_SAMPLES {
            return Err(invalid(
                path,
                format!("line {line}: more than {MAX_TRACK_SAMPLES} samples (the limit for {MAX_TRACK_SECONDS} s)"),
            ));
        }
        data.push((line, r));
    }
    let field_error = |c: usize, line: u64, reason: &str| {
        invalid(
            path,
            format!("line {line}: column {} ({}) {reason}", header[c], c + 1),
        )
    };
    let num = |r: &csv::StringRecord, c: usize, line: u64| -> Result<f64, TrackError> {
        r.get(c)
            .and_then(|v| v.parse::<f64>().ok())
            .ok_or_else(|| field_error(c, line, "is not a number"))
    };
    let mut rows = Vec::with_capacity(data.len());
    for (line, r) in &data {
        let mut row: Row = [0.0; arkit::COUNT + 3];
        for (k, &c) in cols.iter().enumerate() {
            row[k] = check_weight(num(r, c, *line)?).map_err(|e| field_error(c, *line, &e))?;
        }
        for (j, &c) in head_cols.iter().enumerate() {
            row[arkit::COUNT + j] = check_angle(num(r, c, *line)?.to_degrees())
                .map_err(|e| field_error(c, *line, &e))?;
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
                .filter_map(|s| s.split(':').nth(3).and_then(frame_field))
                .map(|f| f.floor().min(1e6) as i64)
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
    let evenly = |n: usize| (0..n).map(|i| i as f64 / fps).collect::<Vec<f64>>();
    let mut times: Vec<f64> = match (&tcs, tc) {
        (Some(t), Some(c)) => t
            .iter()
            .zip(&data)
            .map(|(s, (line, _))| {
                timecode_seconds(s, fps).ok_or_else(|| {
                    field_error(
                        c,
                        *line,
                        &format!("is not a timecode HH:MM:SS:FF[.fff] ({s:?})"),
                    )
                })
            })
            .collect::<Result<_, _>>()?,
        _ => evenly(rows.len()),
    };
    if times.windows(2).any(|w| w[1] <= w[0]) {
        log::warn!(
            "track {}: timecodes do not strictly increase; taking the samples as evenly spaced at {fps} fps",
            path.display()
        );
        times = evenly(rows.len());
    }
    if let (Some(&t0), Some(&t)) = (times.first(), times.last()) {
        let line = data.last().map_or(0, |(l, _)| *l);
        check_span(path, line, "timecode", t0, t, times.len())?;
    }
    Ok((times, rows))
}

/// Linear interpolation onto t0 + n / 25 (the toolkit's `resample`), weights clamped to [0, 1]. `times` are
/// finite, non-decreasing and span at most [`MAX_TRACK_SECONDS`] (checked by the parsers).
fn resample(times: &[f64], rows: &[Row]) -> Track {
    let t0 = times[0];
    let span = (times[times.len() - 1] - t0).clamp(0.0, MAX_TRACK_SECONDS);
    let n = (span * FPS + 1e-6).floor() as usize + 1;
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

    /// The JSONL of `jsonl_fields_of_the_wrong_type_are_errors_naming_the_line`: frames at `times`, all
    /// weights `w`, yaw `yaw`.
    fn jsonl(times: &[&str], w: &str, yaw: &str) -> String {
        let names: Vec<String> = arkit::NAMES.iter().map(|n| format!("\"{n}\"")).collect();
        let mut s = format!(
            "{{\"format\":\"adamesh-animation\",\"fps\":25,\"blendshape_names\":[{}]}}\n",
            names.join(",")
        );
        let ws = vec![w; arkit::COUNT].join(",");
        for t in times {
            s.push_str(&format!(
                "{{\"time\":{t},\"blendshapes\":[{ws}],\"head\":{{\"yaw\":{yaw}}}}}\n"
            ));
        }
        s
    }

    fn err(name: &str, text: &str) -> String {
        read_text(name, text).unwrap_err().to_string()
    }

    #[test]
    fn the_shipped_reference_tracks_pass_the_checks() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/profiles");
        for f in ["example.ref.csv", "default.ref.jsonl"] {
            let t = Track::read(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert!(t.len() > 200, "{f}: {}", t.len());
        }
    }

    #[test]
    fn track_durations_are_bounded_before_allocating() {
        // The fuzz case: a last frame at 1e6 s asked for 25 million frames (5.2 GB).
        let e = err("a.jsonl", &jsonl(&["0", "0.04", "1e6"], "0", "0"));
        assert!(
            e.contains("a.jsonl") && e.contains("line 4") && e.contains("`time`"),
            "{e}"
        );
        assert!(e.contains(&format!("at most {MAX_TRACK_SECONDS} s")), "{e}");
        // Just within the limit is fine; the span counts, not the absolute time.
        let t = read_text("a.jsonl", &jsonl(&["5000", "5600"], "0", "0")).unwrap();
        assert_eq!(t.len(), 15001);
        // Times must not decrease.
        let e = err("a.jsonl", &jsonl(&["0", "0.08", "0.04"], "0", "0"));
        assert!(e.contains("line 4") && e.contains("decrease"), "{e}");
        // Timecodes: 1000 h (18.7 GB before), a frame field of 1e16 (a capacity-overflow panic before).
        let csv = livelink_csv();
        let last = csv.lines().last().unwrap().to_string();
        let far = csv.replace(&last, &last.replacen("00:00:01:", "1000:00:01:", 1));
        let e = err("t.csv", &far);
        assert!(e.contains("line 121") && e.contains("timecode"), "{e}");
        let huge = csv.replace(&last, &last.replacen(":59.000,", ":1e16,", 1));
        let e = err("t.csv", &huge);
        assert!(e.contains("t.csv") && e.contains("at most"), "{e}");
        let e = err(
            "t.csv",
            &csv.replace(&last, &last.replacen("00:00:01:", "x:00:01:", 1)),
        );
        assert!(
            e.contains("line 121") && e.contains("column Timecode (1)"),
            "{e}"
        );
        // Without timecodes, too many samples are refused before they are resampled.
        let mut many = String::from(csv.lines().next().unwrap());
        many.push('\n');
        let row = last
            .split_once(',')
            .unwrap()
            .1
            .replacen("00:00:01:59.000,", "", 1);
        let row = format!("00:00:00:00.000,{row}\n");
        for _ in 0..=MAX_TRACK_SAMPLES {
            many.push_str(&row);
        }
        let e = err("t.csv", &many);
        assert!(
            e.contains(&format!("more than {MAX_TRACK_SAMPLES} samples")),
            "{e}"
        );
    }

    #[test]
    fn out_of_range_values_are_errors_naming_line_and_column() {
        let e = err("a.jsonl", &jsonl(&["0", "0.04"], "1e308", "0"));
        assert!(e.contains("line 2") && e.contains(arkit::NAMES[0]), "{e}");
        assert!(e.contains("[-0.05, 1.05]"), "{e}");
        assert!(read_text("a.jsonl", &jsonl(&["0", "0.04"], "1.04", "0")).is_ok());
        let e = err("a.jsonl", &jsonl(&["0", "0.04"], "0", "1e308"));
        assert!(
            e.contains("line 2") && e.contains("yaw") && e.contains("±180"),
            "{e}"
        );
        let e = err("a.jsonl", &jsonl(&["0", "0.04"], "0", "-181"));
        assert!(e.contains("yaw"), "{e}");
        // A frame with fewer weights than the header names.
        let short = jsonl(&["0", "0.04"], "0", "0").replacen("[0,0,", "[0,", 1);
        let e = err("a.jsonl", &short);
        assert!(e.contains("line 2") && e.contains("no number for"), "{e}");
        let e = err(
            "a.jsonl",
            &jsonl(&["0", "0.04"], "0", "0").replacen("\"fps\":25", "\"fps\":0", 1),
        );
        assert!(e.contains("line 1") && e.contains("fps"), "{e}");

        let mut lines: Vec<String> = livelink_csv().lines().map(str::to_string).collect();
        let col = arkit::livelink_name(0).unwrap();
        for bad in ["NaN", "inf", "1.5", "-0.2"] {
            let mut l = lines.clone();
            l[3] = l[3].replacen(",0.5", &format!(",{bad}"), 1);
            let e = err("bad.csv", &(l.join("\n") + "\n"));
            assert!(
                e.contains("line 4") && e.contains(&format!("column {col} (3)")),
                "{bad}: {e}"
            );
            assert!(e.contains("[-0.05, 1.05]"), "{e}");
        }
        // HeadYaw is column 55; 4 rad is 229°.
        let fields: Vec<&str> = lines[5].split(',').collect();
        let mut f: Vec<String> = fields.iter().map(|s| s.to_string()).collect();
        f[54] = "4".into();
        lines[5] = f.join(",");
        let e = err("bad.csv", &(lines.join("\n") + "\n"));
        assert!(
            e.contains("line 6") && e.contains("column HeadYaw (55)") && e.contains("±180"),
            "{e}"
        );
    }

    #[test]
    fn csv_without_face_or_head_columns_names_them() {
        let csv = livelink_csv();
        let drop = |cols: &[&str]| -> String {
            let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
            let keep: Vec<usize> = (0..header.len())
                .filter(|i| !cols.contains(&header[*i]))
                .collect();
            csv.lines()
                .map(|l| {
                    let f: Vec<&str> = l.split(',').collect();
                    keep.iter().map(|&i| f[i]).collect::<Vec<_>>().join(",") + "\n"
                })
                .collect()
        };
        let e = err("t.csv", &drop(&["HeadYaw", "HeadRoll"]));
        assert!(e.contains("lacks columns HeadYaw, HeadRoll"), "{e}");
        let e = err("t.csv", &drop(&["JawOpen"]));
        assert!(e.contains("lacks column JawOpen ("), "{e}");
        let e = err(
            "t.csv",
            "Timecode,HeadYaw,HeadPitch,HeadRoll\n00:00:00:00.000,0,0,0\n",
        );
        assert!(
            e.contains("lacks columns EyeBlinkLeft") && e.contains("and 44 more"),
            "{e}"
        );
    }

    #[cfg(unix)]
    #[test]
    fn only_regular_files_within_the_size_limit_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("t.csv");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = Track::read(&fifo).unwrap_err().to_string();
        assert!(e.contains("FIFO"), "{e}");
        let big = dir.path().join("big.jsonl");
        std::fs::File::create(&big)
            .unwrap()
            .set_len(MAX_TRACK_BYTES + 1)
            .unwrap();
        let e = Track::read(&big).unwrap_err().to_string();
        assert!(e.contains("more than"), "{e}");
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
