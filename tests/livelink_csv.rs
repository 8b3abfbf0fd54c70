//! `adamesh render -o anim.csv`: the LiveLink Face CSV read back with Python's csv module
//! (tests/interop/livelink_csv_check.py), the demo's every row with its own timecode (frame n at 25 fps).

mod common;
#[path = "interop/run.rs"]
mod interop;

use common::*;

#[test]
fn render_writes_a_livelink_csv_with_one_timecode_per_frame() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("demo.csv");
    let jsonl = dir.path().join("demo.jsonl");
    for out in [&csv, &jsonl] {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .args(["--models", fixture_models().to_str().unwrap(), "render"])
            .arg(demo_wav())
            .arg("-o")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let (fps, frames) = adamesh::sink::jsonl::read_jsonl(&jsonl).unwrap();
    assert!(frames.len() > 200, "{}", frames.len());
    let summary = interop::run(
        "livelink_csv_check.py",
        &[
            csv.as_os_str(),
            fps.to_string().as_ref(),
            frames.len().to_string().as_ref(),
        ],
    );
    assert_eq!(summary["rows"], frames.len());
}
