//! Golden test of the Rust adaptation (src/adapt/) against the toolkit's `adapt()`: the fixture
//! tests/fixtures/adapt_golden/ (made by `python -m adamesh_train.expression.golden`) holds a small random-weight
//! model, a reference, the toolkit's initial A matrices and crop starts, and what the toolkit computed with them
//! (dropout off): the per-step losses, the merged weights, the profile's identity/style offsets and the merged
//! ONNX's output on a probe. The Rust adapter replays the same run.
//!
//! Tolerances: both sides compute in f32 with different summation orders (candle's gemm vs PyTorch's), so each
//! step's loss differs by float rounding, and Adam turns a rounding-sized gradient difference into an update
//! difference of the same relative size. Measured (12 steps): losses within 2.6e-6 relative, merged weights
//! within 1.5e-5 absolute, identity/style within 1.5e-6, the merged ONNX's and the candle forward's outputs
//! within 1.5e-6 of the toolkit's merged export. The bounds (loss 1e-4 relative, weights, vectors and outputs
//! 1e-4 absolute) leave a margin of 7 to 40 over that while still failing on any real mismatch (one wrong
//! operation changes the first losses by percents).

use adamesh::adapt::model::{BaseWeights, Net, N_OUT};
use adamesh::adapt::molora;
use adamesh::adapt::onnx_merge::merge_onnx;
use adamesh::adapt::train::{adapt, reference_vectors, AdaptOptions, Injected, Reference};
use adamesh::container::Container;
use adamesh::model::{OnnxModel, Role};
use candle_core::{Device, Tensor};
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/adapt_golden")
        .join(name)
}

struct Golden {
    c: Container,
    base: BaseWeights,
    reference: Reference,
    opts: AdaptOptions,
    inject: Injected,
}

fn load() -> Golden {
    let base = BaseWeights::load(&fixture("model.weights.amdb")).unwrap();
    let c = Container::read(&fixture("golden.amdb")).unwrap();
    let (fshape, features) = c.f32("features").unwrap();
    let (_, track) = c.f32("track").unwrap();
    let (sshape, starts) = c.i64("crop_starts").unwrap();
    let m = |k: &str| c.meta.get(k).and_then(|v| v.as_f64()).unwrap();
    let opts = AdaptOptions {
        steps: m("steps") as usize,
        batch: m("batch") as usize,
        crop: m("crop") as usize,
        lr: m("lr"),
        lip_weight: m("lip_weight"),
        bilabial_weight: m("bilabial_weight"),
        dropout: false,
        time_limit_s: 1e9,
        ..Default::default()
    };
    assert_eq!(sshape, [opts.steps, opts.batch]);
    let mut inject = Injected {
        starts: starts
            .chunks(opts.batch)
            .map(|s| s.iter().map(|&x| x as usize).collect())
            .collect(),
        ..Default::default()
    };
    for (name, t) in &c.tensors {
        let Some(rest) = name.strip_prefix("init.") else {
            continue;
        };
        let (layer, a) = rest.rsplit_once(".A").unwrap();
        let i: usize = a.parse().unwrap();
        let v = inject.a.entry(layer.to_string()).or_default();
        if v.len() <= i {
            v.resize(i + 1, Vec::new());
        }
        let adamesh::container::Data::F32(d) = &t.data else {
            panic!("{name}")
        };
        v[i] = d.clone();
    }
    let reference = Reference {
        features: features.to_vec(),
        feature_dim: fshape[1],
        track: track.to_vec(),
    };
    Golden {
        c,
        base,
        reference,
        opts,
        inject,
    }
}

fn max_abs(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn replays_the_toolkit_adaptation() {
    let g = load();
    let adapted = adapt(&g.base, &g.reference, &g.opts, Some(&g.inject), |_| true).unwrap();
    // Every layer the toolkit adapted, and no other.
    let layers: Vec<&String> = adapted.branches.keys().collect();
    let toolkit: Vec<&String> = g.inject.a.keys().collect();
    assert_eq!(layers, toolkit);
    let (_, want_loss) = g.c.f32("loss").unwrap();
    let (_, want_l1) = g.c.f32("l1").unwrap();
    assert_eq!(adapted.parts.len(), want_loss.len());
    let mut worst = 0f32;
    for (i, (p, (&wl, &w1))) in adapted
        .parts
        .iter()
        .zip(want_loss.iter().zip(want_l1))
        .enumerate()
    {
        let rel = ((p.loss - wl) / wl).abs().max(((p.l1 - w1) / w1).abs());
        worst = worst.max(rel);
        assert!(
            rel < 1e-4,
            "step {}: loss {} vs toolkit {wl}, l1 {} vs {w1}",
            i + 1,
            p.loss,
            p.l1
        );
    }
    eprintln!("worst relative loss difference over the steps: {worst:e}");
    // The losses move: the replay is not trivially equal.
    assert!(want_loss[want_loss.len() - 1] < 0.8 * want_loss[0]);
    let merged = molora::merged(&g.base, &adapted.branches).unwrap();
    let mut wworst = 0f32;
    for (name, (_, v)) in &merged {
        let (_, want) = g.c.f32(&format!("merged.{name}")).unwrap();
        let d = max_abs(v, want);
        wworst = wworst.max(d);
        assert!(d < 1e-4, "{name}: merged weights differ by {d}");
    }
    eprintln!("worst merged weight difference: {wworst:e}");
    let (i, s) = reference_vectors(&g.base, &adapted, &g.reference).unwrap();
    let di = max_abs(&i, g.c.f32("identity").unwrap().1);
    let ds = max_abs(&s, g.c.f32("style").unwrap().1);
    eprintln!("identity / style differences: {di:e} / {ds:e}");
    assert!(di < 1e-4 && ds < 1e-4, "identity {di}, style {ds}");

    // The merged ONNX written from the base ONNX gives the toolkit's merged export's output, and so does the
    // candle forward on the merged weights.
    let base_onnx = std::fs::read(fixture("model.onnx")).unwrap();
    let bytes = merge_onnx(
        &base_onnx,
        &merged,
        &[("profile".to_string(), "golden".to_string())],
    )
    .unwrap();
    let mut m =
        OnnxModel::load_bytes(&fixture("merged.onnx"), &bytes, Some(Role::Expression), 1).unwrap();
    assert_eq!(
        m.info.metadata.get("profile").map(String::as_str),
        Some("golden")
    );
    let (pshape, probe) = g.c.f32("probe_features").unwrap();
    let (_, want) = g.c.f32("probe_blendshapes").unwrap();
    let (oshape, out) = m
        .run(
            &[
                ("features", pshape, probe),
                ("identity", &[1, i.len()], g.c.f32("identity").unwrap().1),
                ("style", &[1, s.len()], g.c.f32("style").unwrap().1),
            ],
            "blendshapes",
        )
        .unwrap();
    assert_eq!(oshape, [1, pshape[1] / 2, N_OUT]);
    let d = max_abs(&out, want);
    eprintln!("merged ONNX (Rust-written) vs the toolkit's merged export: {d:e}");
    assert!(d < 1e-4, "merged ONNX output differs by {d}");

    let mut w = g.base.tensors.clone();
    for (name, (shape, v)) in &merged {
        w.insert(
            name.clone(),
            Tensor::from_slice(v, shape.as_slice(), &Device::Cpu).unwrap(),
        );
    }
    let abs = |v: &[f32], zero: &str| -> Tensor {
        let z = &g.base.host[zero].1;
        let a: Vec<f32> = v.iter().zip(z).map(|(x, z)| x + z).collect();
        Tensor::from_vec(a, (1, v.len()), &Device::Cpu).unwrap()
    };
    let mut net = Net {
        cfg: &g.base.cfg,
        w: &w,
        dropout: None,
    };
    let f = Tensor::from_slice(probe, pshape, &Device::Cpu).unwrap();
    let h = net.audio(&f).unwrap();
    let y = net
        .decode_audio(&h, &abs(&i, "identity_ref"), &abs(&s, "style_ref"))
        .unwrap();
    let y: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
    let d = max_abs(&y, want);
    eprintln!("candle forward on the merged weights vs the toolkit's merged export: {d:e}");
    assert!(d < 1e-4, "candle forward differs by {d}");
}

#[test]
fn a_wrong_injected_crop_is_refused() {
    let mut g = load();
    g.inject.starts[0][0] = 10_000;
    let e = adapt(&g.base, &g.reference, &g.opts, Some(&g.inject), |_| true)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("injected crops of step 1"), "{e}");
}
