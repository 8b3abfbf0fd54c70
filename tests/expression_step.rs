//! The expression step graph in the runtime (models/expression.step.onnx): a pipeline that runs it gives the
//! frames of the window graph's pipeline on real speech (assets/demo/demo.wav), with the base model, with
//! example.profile's merged weights, across profile switches mid-stream (cross-fades) and a reset.

mod common;

use adamesh::frame::OutputFrame;
use adamesh::pipeline::{offline, Models, Pipeline, ProfileSwitch, StreamingStage};
use adamesh::profile::Profile;
use common::*;
use std::path::PathBuf;

fn example_profile() -> PathBuf {
    bundled_models_dir().join("profiles/example.profile")
}

/// A live pipeline on the bundled models (no pose: the faces are compared); `step` = keep the step graph.
fn pipeline(step: bool, rate: u32, hop_frames: usize) -> Pipeline {
    let mut models = Models::load_with(&bundled_models_dir(), 1, false).expect("bundled models");
    assert!(
        models.expression_step.is_some(),
        "the bundle lists the step graph"
    );
    if !step {
        models.expression_step = None;
    }
    let mut cfg = adamesh::config::Config::default();
    cfg.stream.hop_frames = hop_frames;
    let p = Pipeline::new(models, rate, &cfg.stream).expect("pipeline");
    assert_eq!(p.expression_is_stepped(), step);
    p
}

fn switch_to(p: &Pipeline, profile: Option<&Profile>) -> ProfileSwitch {
    ProfileSwitch {
        expression: profile.map(|pr| {
            let e = pr
                .expression_for(&p.expression_base(), 1)
                .expect("binds")
                .expect("has an expression part");
            if p.expression_is_stepped() {
                assert!(
                    e.step_model.is_some(),
                    "the merged model becomes a step graph"
                );
            }
            e
        }),
        pose_style: None,
    }
}

enum Event {
    Switch(Option<PathBuf>),
    Reset,
}

/// Streams `mono` in 40 ms blocks; `events` (block index, event) happen before that block.
fn run(step: bool, mono: &[f32], rate: u32, events: &[(usize, Event)]) -> Vec<OutputFrame> {
    run_hop(step, mono, rate, events, 1)
}

fn run_hop(
    step: bool,
    mono: &[f32],
    rate: u32,
    events: &[(usize, Event)],
    hop_frames: usize,
) -> Vec<OutputFrame> {
    let mut p = pipeline(step, rate, hop_frames);
    let mut out = Vec::new();
    let mut buf = Vec::new();
    let hop = rate as usize / 25;
    for (i, chunk) in mono.chunks(hop).enumerate() {
        for (_, e) in events.iter().filter(|(at, _)| *at == i) {
            match e {
                Event::Switch(path) => {
                    let profile = path.as_ref().map(|x| Profile::read(x).expect("profile"));
                    let s = switch_to(&p, profile.as_ref());
                    assert!(p.profile_sender().try_send(s).is_ok());
                }
                Event::Reset => p.reset(),
            }
        }
        p.step(chunk, &mut buf).expect("step");
        out.extend(buf.drain(..).map(|f| offline::to_output(&f)));
    }
    // The active profile's caches filled within the fade: it runs the step graph again.
    assert_eq!(p.expression_is_stepped(), step);
    p.finish(&mut buf).expect("finish");
    out.extend(buf.drain(..).map(|f| offline::to_output(&f)));
    out
}

fn worst(a: &[OutputFrame], b: &[OutputFrame]) -> f32 {
    assert_eq!(a.len(), b.len(), "same frame count");
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| {
            assert_eq!(x.index, y.index);
            x.face
                .weights
                .iter()
                .zip(&y.face.weights)
                .map(|(p, q)| (p - q).abs())
        })
        .fold(0.0, f32::max)
}

const TOL: f32 = 1e-5;

#[test]
fn stepped_frames_equal_windowed_frames_with_the_base_model() {
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 6];
    let (a, b) = (run(true, mono, rate, &[]), run(false, mono, rate, &[]));
    assert!(a.len() >= 149);
    let d = worst(&a, &b);
    eprintln!("stepped vs windowed, base model: max {d:e}");
    assert!(d < TOL, "stepped vs windowed: {d:e}");
    // The faces move (the comparison is not between constants).
    let span = a
        .iter()
        .map(|f| f.face.weights[arkit_jaw_open()])
        .fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    assert!(span.1 - span.0 > 0.05, "jawOpen range {span:?}");
}

fn arkit_jaw_open() -> usize {
    adamesh::arkit::NAMES
        .iter()
        .position(|n| *n == "jawOpen")
        .expect("jawOpen")
}

#[test]
fn stepped_frames_equal_windowed_frames_with_a_profile_switches_and_a_reset() {
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 8];
    let ex = Some(example_profile());
    // From the start (applied before the first block, cross-fading from the neutral style as a live switch
    // does), back to the base model mid-stream, a reset (a gap), then the profile again.
    let events = [
        (0, Event::Switch(ex.clone())),
        (60, Event::Switch(None)),
        (63, Event::Switch(ex.clone())),
        (120, Event::Reset),
        (150, Event::Switch(None)),
        (190, Event::Switch(ex.clone())),
    ];
    let (a, b) = (
        run(true, mono, rate, &events),
        run(false, mono, rate, &events),
    );
    let d = worst(&a, &b);
    eprintln!("stepped vs windowed, example.profile + switches + reset: max {d:e}");
    assert!(d < TOL, "stepped vs windowed with switches: {d:e}");
    // The profile changes the face (so the merged weights did reach the step graph).
    let base = run(true, mono, rate, &[]);
    assert!(worst(&a[..50], &base[..50]) > 1e-2);
}

#[test]
fn two_frame_steps_are_stepped_frame_by_frame() {
    // stream.hop_frames = 2: each window of 2 new frames is 2 step calls; a switch warms 16 frames per window.
    let (mono, rate) = demo_mono();
    let mono = &mono[..rate as usize * 4];
    let events = [(40, Event::Switch(Some(example_profile())))];
    let a = run_hop(true, mono, rate, &events, 2);
    let b = run_hop(false, mono, rate, &events, 2);
    let d = worst(&a, &b);
    assert!(d < TOL, "stepped vs windowed, 2-frame steps: {d:e}");
}
