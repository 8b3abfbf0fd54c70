//! glTF takes checked by outside decoders: `adamesh render demo.wav -o take.jsonl --gltf take.glb` (the binary,
//! the shipped models), then the Khronos glTF validator, Blender's glTF importer (headless) and three.js in
//! headless Chromium read the GLB it wrote (tools/gltf-check/, installed by scripts/setup.sh). A missing tool
//! fails the test. The take, the screenshots and the tools' reports stay in out/gltf-test/.

mod common;

use adamesh::arkit;
use adamesh::frame::{OutputFrame, FPS};
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

struct Rendered {
    dir: PathBuf,
    glb: PathBuf,
    frames: Vec<OutputFrame>,
    /// Seconds of audio in the input.
    duration: f64,
}

/// Renders the demo once for all the tests here.
fn take() -> &'static Rendered {
    static TAKE: OnceLock<Rendered> = OnceLock::new();
    TAKE.get_or_init(|| {
        let dir = root().join("out/gltf-test");
        std::fs::create_dir_all(&dir).unwrap();
        let (glb, jsonl) = (dir.join("take.glb"), dir.join("take.jsonl"));
        let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .args(["--models", bundled_models_dir().to_str().unwrap(), "render"])
            .arg(demo_wav())
            .arg("-o")
            .arg(&jsonl)
            .arg("--gltf")
            .arg(&glb)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let wav = hound::WavReader::open(demo_wav()).unwrap();
        let duration = f64::from(wav.duration()) / f64::from(wav.spec().sample_rate);
        let (_, frames) = adamesh::sink::jsonl::read_jsonl(&jsonl).unwrap();
        Rendered {
            dir,
            glb,
            frames,
            duration,
        }
    })
}

/// Runs an outside tool; a tool that is not installed fails the test.
fn run(cmd: &mut Command, what: &str) -> Output {
    let o = cmd.output().unwrap_or_else(|e| {
        panic!("cannot run {what} ({e}): install it with scripts/setup.sh (scripts/apt-packages.d/gltf.txt, scripts/setup.d/gltf.sh)")
    });
    assert!(
        o.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    o
}

fn tools() -> PathBuf {
    root().join("tools/gltf-check")
}

#[test]
fn the_audio_is_written_beside_the_take() {
    let t = take();
    let wav = t.dir.join("take.wav");
    assert_eq!(
        std::fs::read(&wav).unwrap(),
        std::fs::read(demo_wav()).unwrap()
    );
    let glb = std::fs::read(&t.glb).unwrap();
    let n = u32::from_le_bytes([glb[12], glb[13], glb[14], glb[15]]) as usize;
    let j: serde_json::Value = serde_json::from_slice(&glb[20..20 + n]).unwrap();
    assert_eq!(j["asset"]["extras"]["audio"], "take.wav");
}

#[test]
fn the_khronos_validator_finds_no_errors_and_no_warnings() {
    let t = take();
    let o = run(
        Command::new("node")
            .arg(tools().join("validate.mjs"))
            .arg(&t.glb),
        "node tools/gltf-check/validate.mjs (gltf-validator)",
    );
    std::fs::write(t.dir.join("validator.json"), &o.stdout).unwrap();
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let issues = &r["issues"];
    assert_eq!(issues["numErrors"], 0, "{}", issues["messages"]);
    assert_eq!(issues["numWarnings"], 0, "{}", issues["messages"]);
    assert_eq!(r["info"]["animationCount"], 1);
    assert_eq!(r["info"]["hasMorphTargets"], true);
    assert_eq!(r["info"]["materialCount"], 7);
}

#[test]
fn the_head_alone_is_valid_too() {
    // What a browser client loads before any take (issue 15): the head with its morph targets, no animation.
    let avatar = adamesh::viewer::Avatar::load(adamesh::viewer::Avatar::default_path()).unwrap();
    let path = root().join("out/gltf-test/head.glb");
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    adamesh::safe_io::write_atomic(&path, &adamesh::gltf::head_glb(&avatar).unwrap()).unwrap();
    let o = run(
        Command::new("node")
            .arg(tools().join("validate.mjs"))
            .arg(&path),
        "node tools/gltf-check/validate.mjs (gltf-validator)",
    );
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let issues = &r["issues"];
    assert_eq!(issues["numErrors"], 0, "{}", issues["messages"]);
    assert_eq!(issues["numWarnings"], 0, "{}", issues["messages"]);
    assert_eq!(r["info"]["animationCount"], 0);
    assert_eq!(r["info"]["hasMorphTargets"], true);
}

/// Blender's output line with our script's JSON.
fn blender_report(glb: &Path) -> serde_json::Value {
    let o = run(
        Command::new("blender")
            .args(["-b", "--factory-startup", "-noaudio", "--python"])
            .arg(tools().join("blender_import.py"))
            .arg("--")
            .arg(glb)
            .arg(format!("{FPS}")),
        "blender (headless glTF import)",
    );
    let out = String::from_utf8_lossy(&o.stdout);
    let line = out
        .lines()
        .find_map(|l| l.strip_prefix("ADAMESH_GLTF "))
        .unwrap_or_else(|| panic!("no report from Blender:\n{out}"));
    serde_json::from_str(line).unwrap()
}

#[test]
fn blender_imports_52_shape_keys_and_an_action_as_long_as_the_take() {
    let t = take();
    let r = blender_report(&t.glb);
    std::fs::write(t.dir.join("blender.json"), r.to_string()).unwrap();
    assert_eq!(r["result"], serde_json::json!(["FINISHED"]), "{r}");
    assert_eq!(r["fps"], 25.0);
    let meshes = r["meshes"].as_array().unwrap();
    assert_eq!(meshes.len(), 1, "{r}");
    let mut expected = vec!["Basis"];
    expected.extend(arkit::NAMES);
    assert_eq!(meshes[0]["shape_keys"], serde_json::json!(expected));
    // Skinned to the neck and head joints: the mesh is under the armature Blender made of them.
    let armature = r["objects"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["type"] == "ARMATURE")
        .unwrap_or_else(|| panic!("no armature: {r}"));
    assert_eq!(meshes[0]["parent"], armature["name"]);
    let actions = r["actions"].as_array().unwrap();
    let frames = t.duration * FPS;
    let find = |root: &str| {
        actions
            .iter()
            .find(|a| a["id_root"] == root)
            .unwrap_or_else(|| panic!("no {root} action: {r}"))
    };
    // The shape keys' action (52 weight curves) and the head bone's rotation, both as long as the audio.
    let (keys, head) = (find("KEY"), find("OBJECT"));
    assert_eq!(keys["fcurves"], arkit::COUNT);
    assert_eq!(keys["name"], meshes[0]["shape_key_action"]);
    assert_eq!(
        head["paths"],
        serde_json::json!(["pose.bones[\"head\"].rotation_quaternion"])
    );
    for a in [keys, head] {
        let range = &a["frame_range"];
        let (start, end) = (range[0].as_f64().unwrap(), range[1].as_f64().unwrap());
        assert!(start.abs() < 1e-3, "{a}");
        assert!(
            (end - start - frames).abs() < 0.01,
            "{a}: expected {frames} frames"
        );
    }
}

/// Mean absolute RGB difference of two images inside a box, and the share of its pixels that are dark.
fn compare(
    a: &adamesh::viewer::RgbaImage,
    b: &adamesh::viewer::RgbaImage,
    bx: [u32; 4],
) -> (f64, f64, f64) {
    let (mut diff, mut dark_a, mut dark_b, mut n) = (0.0, 0.0, 0.0, 0.0);
    for y in bx[1]..bx[3] {
        for x in bx[0]..bx[2] {
            let (p, q) = (a.pixel(x, y), b.pixel(x, y));
            diff += (0..3)
                .map(|c| (f64::from(p[c]) - f64::from(q[c])).abs())
                .sum::<f64>()
                / 3.0;
            let luma = |p: [u8; 4]| u32::from(p[0]) + u32::from(p[1]) + u32::from(p[2]);
            dark_a += f64::from(u8::from(luma(p) < 90));
            dark_b += f64::from(u8::from(luma(q) < 90));
            n += 1.0;
        }
    }
    (diff / n, dark_a / n, dark_b / n)
}

#[test]
fn threejs_in_headless_chromium_plays_the_take_with_the_mouth_open() {
    let t = take();
    let shots = t.dir.join("threejs");
    let o = run(
        Command::new("node")
            .arg(tools().join("screenshot.mjs"))
            .arg(&t.glb)
            .arg(&shots),
        "node tools/gltf-check/screenshot.mjs (three.js in Chromium)",
    );
    std::fs::write(t.dir.join("threejs.json"), &o.stdout).unwrap();
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["targetNames"], serde_json::json!(arkit::NAMES.to_vec()));
    assert!(
        (r["duration"].as_f64().unwrap() - t.duration).abs() < 1e-3,
        "{r}"
    );
    // The page picked the frame with the largest jawOpen from the GLB: the same as in the JSONL take.
    let jaw = arkit::idx::JAW_OPEN;
    let open = t
        .frames
        .iter()
        .max_by(|a, b| a.face.weights[jaw].total_cmp(&b.face.weights[jaw]))
        .unwrap();
    assert!(
        (r["openTime"].as_f64().unwrap() - open.time).abs() < 1e-4,
        "{r}"
    );
    assert!(
        (r["open"]["jawOpen"].as_f64().unwrap() - f64::from(open.face.weights[jaw])).abs() < 1e-4
    );
    assert!(r["open"]["jawOpen"].as_f64().unwrap() > 0.3, "{r}");
    assert!(r["closed"]["jawOpen"].as_f64().unwrap() < 0.1, "{r}");

    let img = |n: &str| read_png(&shots.join(n));
    let (a, b) = (img("open.png"), img("closed.png"));
    let size = r["size"].as_u64().unwrap() as u32;
    assert_eq!((a.width, a.height), (size, size));
    // The mouth region: the union of the mouth cavity's boxes in both shots.
    let bx: Vec<u32> = (0..4)
        .map(|i| {
            let (p, q) = (
                r["open"]["mouthBox"][i].as_i64().unwrap(),
                r["closed"]["mouthBox"][i].as_i64().unwrap(),
            );
            (if i < 2 { p.min(q) } else { p.max(q) }).clamp(0, i64::from(size)) as u32
        })
        .collect();
    assert!(bx[2] > bx[0] + 10 && bx[3] > bx[1] + 10, "{bx:?}");
    let (diff, dark_open, dark_closed) = compare(&a, &b, [bx[0], bx[1], bx[2], bx[3]]);
    eprintln!("mouth region {bx:?}: mean difference {diff:.1}, dark share {dark_open:.3} open, {dark_closed:.3} closed");
    assert!(
        diff > 8.0,
        "the mouth looks the same open and closed: {diff}"
    );
    assert!(
        dark_open > dark_closed + 0.03,
        "the open mouth shows no more of its dark inside: {dark_open} vs {dark_closed}"
    );
    // Not a blank render: the face is not the background.
    assert_ne!(a.pixel(size / 2, size / 2), a.pixel(2, 2));
}
