//! An Xvfb server for window tests, on a free display number, killed on drop.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub struct Xvfb {
    child: Child,
    pub display: String,
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn start_xvfb() -> Xvfb {
    start_xvfb_with(&[])
}

/// [`start_xvfb`] with extra server arguments (e.g. `+extension Composite`).
pub fn start_xvfb_with(extra: &[&str]) -> Xvfb {
    // A display is taken while its lock file names a live process; the lock and socket of a server that was
    // killed stay behind (Xvfb itself replaces such stale locks), so they do not count.
    let live_lock = |n: u32| {
        std::fs::read_to_string(format!("/tmp/.X{n}-lock"))
            .ok()
            .and_then(|t| t.trim().parse::<u32>().ok())
            .is_some_and(|pid| Path::new(&format!("/proc/{pid}")).exists())
    };
    let n = (90..140)
        .find(|&n| !live_lock(n))
        .expect("no free X display number in 90..140");
    let _ = std::fs::remove_file(format!("/tmp/.X{n}-lock"));
    let _ = std::fs::remove_file(format!("/tmp/.X11-unix/X{n}"));
    let display = format!(":{n}");
    let child = Command::new("Xvfb")
        .args([
            display.as_str(),
            "-screen",
            "0",
            "800x600x24",
            "-nolisten",
            "tcp",
        ])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start Xvfb (apt-get install xvfb): {e}"));
    let sock = PathBuf::from(format!("/tmp/.X11-unix/X{n}"));
    let t = Instant::now();
    while !sock.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "Xvfb {display} did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    Xvfb { child, display }
}
