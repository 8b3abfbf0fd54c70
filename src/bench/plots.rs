//! `adamesh bench`'s PNG plots, drawn with `plotters` into an RGB buffer and encoded with `png`: the latency
//! histogram, per-frame latency over time, and the worker's CPU share over time. Text uses the bundled DejaVu
//! Sans (assets/fonts), so no system font is looked up.

use super::BenchError;
use crate::live::intervals::{FrameSample, IntervalRow};
use plotters::prelude::*;
use std::path::Path;

/// Plot size in pixels.
pub const WIDTH: u32 = 900;
pub const HEIGHT: u32 = 500;

const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

fn register_font() -> Result<(), BenchError> {
    plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
        .map_err(|_| BenchError::Plot("the bundled font cannot be read".into()))
}

fn plot_err(e: impl std::fmt::Display) -> BenchError {
    BenchError::Plot(e.to_string())
}

/// Draws into a fresh white buffer with `draw` and writes it to `path` as PNG.
fn write_png(
    path: &Path,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), BenchError>,
) -> Result<(), BenchError> {
    register_font()?;
    let mut rgb = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        draw(&root)?;
        root.present().map_err(plot_err)?;
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, WIDTH, HEIGHT);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(plot_err)?;
        w.write_image_data(&rgb).map_err(plot_err)?;
        w.finish().map_err(plot_err)?;
    }
    crate::safe_io::write_atomic(path, &bytes)?;
    Ok(())
}

/// Histogram of capture -> ready latency (1 ms bins), with the algorithmic floor marked.
pub fn latency_histogram(
    path: &Path,
    frames: &[FrameSample],
    floor_ms: f64,
) -> Result<(), BenchError> {
    let lo = frames
        .iter()
        .map(|f| f.ready_ms)
        .fold(f64::INFINITY, f64::min)
        .min(floor_ms)
        .floor();
    let hi = frames
        .iter()
        .map(|f| f.ready_ms)
        .fold(0.0, f64::max)
        .max(lo + 10.0)
        .ceil()
        + 1.0;
    let bins = ((hi - lo) as usize).clamp(1, 2000);
    let mut counts = vec![0u32; bins];
    for f in frames {
        let b = ((f.ready_ms - lo) as usize).min(bins - 1);
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1);
    write_png(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(
                format!("capture -> ready latency, {} frames", frames.len()),
                (FAMILY, 22),
            )
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(lo..hi, 0u32..top + top / 10 + 1)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("ms")
            .y_desc("frames")
            .label_style((FAMILY, 14))
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x = lo + i as f64;
                Rectangle::new([(x, 0), (x + 1.0, c)], BLUE.mix(0.7).filled())
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(
                [(floor_ms, 0), (floor_ms, top)],
                RED.stroke_width(2),
            ))
            .map_err(plot_err)?
            .label(format!("algorithmic floor {floor_ms:.0} ms"))
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED.stroke_width(2)));
        chart
            .configure_series_labels()
            .label_font((FAMILY, 14))
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(plot_err)
    })
}

/// Per-frame capture -> ready and compute latency over the run.
pub fn latency_over_time(path: &Path, frames: &[FrameSample]) -> Result<(), BenchError> {
    let t0 = frames.first().map_or(0.0, |f| f.audio_time);
    let t1 = frames.last().map_or(1.0, |f| f.audio_time).max(t0 + 1.0) - t0;
    let top = frames.iter().map(|f| f.ready_ms).fold(10.0, f64::max) * 1.1;
    write_png(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption("latency per frame", (FAMILY, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t1, 0.0..top)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("stream time (s)")
            .y_desc("ms")
            .label_style((FAMILY, 14))
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(
                frames.iter().map(|f| (f.audio_time - t0, f.ready_ms)),
                BLUE,
            ))
            .map_err(plot_err)?
            .label("capture -> ready")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
        chart
            .draw_series(LineSeries::new(
                frames.iter().map(|f| (f.audio_time - t0, f.compute_ms)),
                RED,
            ))
            .map_err(plot_err)?
            .label("compute (newest sample -> ready)")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], RED));
        chart
            .configure_series_labels()
            .label_font((FAMILY, 14))
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .map_err(plot_err)
    })
}

/// The worker's share of one core per interval.
pub fn cpu_over_time(path: &Path, rows: &[IntervalRow]) -> Result<(), BenchError> {
    let t1 = rows.last().map_or(1.0, |r| r.end_seconds).max(1.0);
    let top = rows
        .iter()
        .map(|r| r.worker_cpu_share * 100.0)
        .fold(5.0, f64::max)
        * 1.2;
    write_png(path, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption("inference worker CPU (% of one core)", (FAMILY, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t1, 0.0..top)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("time since start (s)")
            .y_desc("%")
            .label_style((FAMILY, 14))
            .draw()
            .map_err(plot_err)?;
        chart
            .draw_series(LineSeries::new(
                rows.iter()
                    .map(|r| (r.end_seconds, r.worker_cpu_share * 100.0)),
                BLUE.stroke_width(2),
            ))
            .map_err(plot_err)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames() -> Vec<FrameSample> {
        (0..200)
            .map(|i| FrameSample {
                audio_time: i as f64 * 0.04,
                ready_ms: 90.0 + (i % 7) as f64,
                compute_ms: 3.0 + (i % 3) as f64,
            })
            .collect()
    }

    fn decoded(path: &Path) -> (u32, u32, Vec<u8>) {
        let d = png::Decoder::new(std::io::BufReader::new(
            std::fs::File::open(path).expect("written"),
        ));
        let mut r = d.read_info().expect("a png");
        let mut buf = vec![0; r.output_buffer_size().expect("size")];
        let info = r.next_frame(&mut buf).expect("a frame");
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    #[test]
    fn plots_are_pngs_with_something_drawn() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = frames();
        let rows: Vec<IntervalRow> = (1..=5)
            .map(|s| IntervalRow {
                end_seconds: s as f64,
                frames: 25,
                ready_p50_ms: Some(92.0),
                ready_p99_ms: Some(96.0),
                ready_max_ms: Some(97.0),
                compute_p99_ms: Some(5.0),
                late: 0,
                held: 0,
                dropped: 0,
                worker_cpu_share: 0.1,
                rss_mb: Some(100.0),
            })
            .collect();
        let paths = [
            dir.path().join("h.png"),
            dir.path().join("t.png"),
            dir.path().join("c.png"),
        ];
        latency_histogram(&paths[0], &f, 85.0).expect("histogram");
        latency_over_time(&paths[1], &f).expect("over time");
        cpu_over_time(&paths[2], &rows).expect("cpu");
        for p in &paths {
            let (w, h, px) = decoded(p);
            assert_eq!((w, h), (WIDTH, HEIGHT));
            let blue = px
                .chunks(3)
                .filter(|c| c[2] > 150 && c[0] < 120 && c[1] < 120)
                .count();
            assert!(blue > 200, "{}: only {blue} blue pixels", p.display());
            let dark = px
                .chunks(3)
                .filter(|c| c[0] < 60 && c[1] < 60 && c[2] < 60)
                .count();
            assert!(
                dark > 500,
                "{}: no axes or text ({dark} dark pixels)",
                p.display()
            );
        }
    }
}
