//! Runs a checker under tests/interop/ with the toolkit's Python (`.venv/bin/python`, made by
//! scripts/setup-python.sh with python-osc and pylivelinkface from training/requirements.txt). A missing
//! interpreter or package fails the test: these checks are the point of the test, never skipped.
//! Included by several test crates (`#[path]`), each using part of it.
#![allow(dead_code)]

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A local UDP socket for a sender under test to send to (20 s read timeout), and its address.
pub fn receiver() -> (UdpSocket, String) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let addr = rx.local_addr().unwrap().to_string();
    (rx, addr)
}

/// Hex of a byte string (the captures are JSON).
pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Writes `capture` as JSON next to the test's temporary files and runs `script` on it; panics with the
/// checker's message when it fails. Returns the checker's stdout (a JSON summary).
pub fn check(script: &str, capture: &serde_json::Value, dir: &Path) -> serde_json::Value {
    let file = dir.join(format!("{script}.capture.json"));
    std::fs::write(&file, serde_json::to_vec(capture).unwrap()).unwrap();
    run(script, &[file.as_os_str()])
}

/// Runs `script` with `args`; panics with its message when it fails. Returns its stdout as JSON.
pub fn run(script: &str, args: &[&std::ffi::OsStr]) -> serde_json::Value {
    let python = root().join(".venv/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run scripts/setup-python.sh (the interop checks need python-osc and pylivelinkface)",
        python.display()
    );
    let out = std::process::Command::new(&python)
        .arg(root().join("tests/interop").join(script))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "{script} printed no JSON summary ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}
