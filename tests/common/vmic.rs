//! The virtual microphone harness (ASSETS.md recipe): a private PulseAudio daemon as the clock and ALSA's `file`
//! plugin feeding a raw file, so real cpal capture receives a WAV's samples at real-time pace. Started and
//! stopped (by pid) by the tests themselves.

use std::path::{Path, PathBuf};
use std::process::Command;

pub struct VirtualMic {
    pub dir: tempfile::TempDir,
    pub raw: PathBuf,
    /// The reference samples (16 kHz mono s16) the mic plays.
    pub samples: Vec<i16>,
}

impl VirtualMic {
    /// Starts a virtual mic playing `wav` (any format; converted to 16 kHz mono s16).
    pub fn start(wav: &Path) -> VirtualMic {
        let dir = tempfile::tempdir().expect("tempdir");
        let raw = dir.path().join("mic.raw");
        let a = adamesh::audio::wav::read_wav(wav).expect("read wav");
        let mono =
            adamesh::audio::resample::resample_all(&a.to_mono(), a.sample_rate, 16000).unwrap();
        let samples: Vec<i16> = mono
            .iter()
            .map(|&s| (s.clamp(-1.0, 1.0) * 32767.0).round() as i16)
            .collect();
        let bytes: Vec<u8> = samples.iter().flat_map(|s| s.to_le_bytes()).collect();
        std::fs::write(&raw, bytes).unwrap();
        let script = super::root().join("scripts/vmic/start.sh");
        let out = Command::new("bash")
            .arg(script)
            .env("VMIC_DIR", dir.path())
            .env("VMIC_RAW", &raw)
            .output()
            .expect("run scripts/vmic/start.sh");
        assert!(
            out.status.success(),
            "virtual mic did not start (is pulseaudio installed? run scripts/setup.sh): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        VirtualMic { dir, raw, samples }
    }

    /// Stops the daemon (the device vanishes for its clients).
    pub fn stop(&self) {
        let _ = Command::new("bash")
            .arg(super::root().join("scripts/vmic/stop.sh"))
            .env("VMIC_DIR", self.dir.path())
            .status();
    }

    /// Starts the daemon again on the same socket (the device comes back).
    pub fn restart(&self) {
        let out = Command::new("bash")
            .arg(super::root().join("scripts/vmic/start.sh"))
            .env("VMIC_DIR", self.dir.path())
            .env("VMIC_RAW", &self.raw)
            .output()
            .expect("restart virtual mic");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// Freezes the audio server for `d` (SIGSTOP, then SIGCONT): a stalled device whose stream resumes.
    #[allow(dead_code)]
    pub fn stall(&self, d: std::time::Duration) {
        let pid = self.pid().expect("virtual mic pid");
        assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0);
        std::thread::sleep(d);
        assert_eq!(unsafe { libc::kill(pid, libc::SIGCONT) }, 0);
    }

    /// Environment a client needs to see the `wavmic` device.
    pub fn env(&self) -> Vec<(String, String)> {
        let d = self.dir.path().display();
        vec![
            ("PULSE_SERVER".into(), format!("unix:{d}/run/native")),
            (
                "ALSA_CONFIG_PATH".into(),
                format!("/usr/share/alsa/alsa.conf:{d}/vmic.conf"),
            ),
        ]
    }

    fn pid(&self) -> Option<i32> {
        std::fs::read_to_string(self.dir.path().join("run/pulse/pid"))
            .ok()?
            .trim()
            .parse()
            .ok()
    }
}

impl Drop for VirtualMic {
    fn drop(&mut self) {
        let pid = self.pid();
        let _ = Command::new("bash")
            .arg(super::root().join("scripts/vmic/stop.sh"))
            .env("VMIC_DIR", self.dir.path())
            .status();
        if let Some(p) = pid {
            assert!(
                !Path::new(&format!("/proc/{p}")).exists() || {
                    std::thread::sleep(std::time::Duration::from_millis(500));
                    !Path::new(&format!("/proc/{p}")).exists()
                },
                "PulseAudio {p} still running"
            );
        }
    }
}
