//! Criterion benchmarks of the hot paths, with the bundled models of models/ (the product's targets are set
//! for them: offline render >= 30x real time, one live step well under the 40 ms hop).
//!
//! cargo bench --bench pipeline

use adamesh::audio::resample::StreamResampler;
use adamesh::audio::ring::capture_ring;
use adamesh::config::Config;
use adamesh::frame::{AnimationFrame, FaceState};
use adamesh::pipeline::{offline, Models, Pipeline};
use adamesh::scheduler::{FrameScheduler, SchedulerSettings};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::path::PathBuf;

fn bundled() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models")
}

fn demo() -> (Vec<f32>, u32) {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets/demo/demo.wav");
    let a = adamesh::audio::wav::read_wav(&p).expect("demo wav");
    (a.to_mono(), a.sample_rate)
}

fn bench_offline(c: &mut Criterion) {
    let (mono, rate) = demo();
    let cfg = Config::default();
    let mut g = c.benchmark_group("offline_render");
    g.sample_size(10);
    g.throughput(Throughput::Elements(
        (mono.len() as f64 / rate as f64 * 25.0) as u64,
    ));
    for (name, batch) in [
        ("demo_10.7s_batched", true),
        ("demo_10.7s_stream_windows", false),
    ] {
        let mut p = {
            let models = Models::load(&bundled(), 1).expect("models");
            if batch {
                Pipeline::offline(models, rate, &cfg.stream).expect("pipeline")
            } else {
                Pipeline::new(models, rate, &cfg.stream).expect("pipeline")
            }
        };
        g.bench_function(name, |b| {
            b.iter(|| {
                use adamesh::pipeline::StreamingStage;
                p.reset();
                offline::render_mono(&mut p, &mono, rate as usize, |_| Ok(()), |_, _| {})
                    .expect("render")
            })
        });
    }
    g.finish();
}

fn bench_live_step(c: &mut Criterion) {
    // One 40 ms hop through resampler + encoder + expression (the step graph, as the bundle lists it), as the
    // worker does it live.
    let (mono, rate) = demo();
    let cfg = Config::default();
    let models = Models::load(&bundled(), 1).expect("models");
    let mut p = Pipeline::new(models, rate, &cfg.stream).expect("pipeline");
    let hop = rate as usize / 25;
    let mut out = Vec::new();
    let mut pos = 0usize;
    use adamesh::pipeline::StreamingStage;
    c.bench_function("live_step_40ms_bundled_models", |b| {
        b.iter(|| {
            if pos + hop > mono.len() {
                p.reset();
                pos = 0;
            }
            p.step(&mono[pos..pos + hop], &mut out).expect("step");
            pos += hop;
            out.clear();
        })
    });
}

fn bench_resampler(c: &mut Criterion) {
    let x: Vec<f32> = (0..48000).map(|i| (i as f32 * 0.01).sin() * 0.3).collect();
    let mut g = c.benchmark_group("resample_to_16k");
    g.throughput(Throughput::Elements(x.len() as u64));
    for rate in [44100u32, 48000] {
        g.bench_function(format!("{rate}_1s"), |b| {
            let mut r = StreamResampler::new(rate, 16000).expect("resampler");
            let mut out = Vec::with_capacity(20000);
            b.iter(|| {
                out.clear();
                r.push(&x[..rate as usize], &mut out).expect("push");
            })
        });
    }
    g.finish();
}

fn bench_callback_push(c: &mut Criterion) {
    let (mut p, mut cons) = capture_ring(1 << 16, 1024);
    let block = vec![0.1f32; 480 * 2];
    let mut sink = vec![0.0f32; 1 << 16];
    c.bench_function("callback_push_10ms_stereo_48k", |b| {
        b.iter(|| {
            p.push_interleaved(&block, 2, 0.0, |s| s);
            cons.pop(&mut sink);
        })
    });
}

fn bench_scheduler(c: &mut Criterion) {
    let s = SchedulerSettings {
        fps: 60.0,
        model_fps: 25.0,
        playout_delay: 0.1,
        hold: 0.2,
        decay: 0.3,
        queue_frames: 64,
    };
    c.bench_function("scheduler_push_and_tick_60fps", |b| {
        let mut sched = FrameScheduler::new(s);
        let mut i = 0u64;
        b.iter(|| {
            sched.push(AnimationFrame {
                index: i,
                audio_time: i as f64 / 25.0,
                capture_time: i as f64 / 25.0 + 0.05,
                ready_time: i as f64 / 25.0 + 0.06,
                face: FaceState::NEUTRAL,
            });
            let now = 0.1 + i as f64 / 25.0;
            sched.tick(now);
            sched.tick(now + 1.0 / 60.0);
            i += 1;
        })
    });
}

criterion_group!(
    benches,
    bench_offline,
    bench_live_step,
    bench_resampler,
    bench_callback_push,
    bench_scheduler
);
criterion_main!(benches);
