//! `render_file` runs in constant memory: the WAV is streamed one second at a time and the pipeline's buffers
//! do not grow with the input's length. Measured as the peak of the Rust heap (a counting global allocator; this
//! file holds one test so nothing else allocates meanwhile).

mod common;

use adamesh::pipeline::offline::{render_file, RenderRequest};
use common::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct PeakAlloc;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for PeakAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if !p.is_null() {
            let now = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static GLOBAL: PeakAlloc = PeakAlloc;

/// Peak heap growth (bytes) over rendering `wav`.
fn render_peak(wav: &std::path::Path, out: &std::path::Path) -> usize {
    let cfg = fixture_config();
    let base = LIVE.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let r = render_file(
        &cfg,
        &RenderRequest {
            speech: wav,
            output: Some(out),
            keep_faces: false,
            stream_windows: false,
        },
        |_, _| {},
    )
    .expect("render");
    assert!(r.frames > 0);
    PEAK.load(Ordering::Relaxed) - base
}

#[test]
fn render_file_peak_memory_does_not_grow_with_the_input() {
    let dir = tempfile::tempdir().unwrap();
    let (mono, rate) = demo_mono();
    let stereo = |secs: usize| -> Vec<f32> {
        let n = rate as usize * secs;
        (0..n).flat_map(|i| [mono[i % mono.len()]; 2]).collect()
    };
    let spec = hound::WavSpec {
        channels: 2,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let (short, long) = (dir.path().join("5s.wav"), dir.path().join("60s.wav"));
    write_wav(&short, spec, &stereo(5));
    write_wav(&long, spec, &stereo(60));
    let out = dir.path().join("o.jsonl");
    // A first render loads what is loaded once (ONNX Runtime environment); not measured.
    render_peak(&short, &out);
    let a = render_peak(&short, &out);
    let b = render_peak(&long, &out);
    // Decoding the 60 s file whole would hold 60 s x 16 kHz x 2 ch x 4 bytes = 7.7 MB, plus its mono copy.
    let whole_file = 60 * rate as usize * 2 * 4;
    assert!(
        b < a + whole_file / 8,
        "peak heap grew with the input: {a} bytes for 5 s, {b} bytes for 60 s"
    );
    eprintln!("peak heap: {a} bytes for 5 s, {b} bytes for 60 s");
}
