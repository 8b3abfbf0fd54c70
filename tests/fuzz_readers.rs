//! Mutation fuzzing of every reader of untrusted files: WAV, the tensor container (profiles, pose database),
//! the model manifest, the config, reference tracks (LiveLink CSV, JSONL) and the avatar.
//!
//! Seeds are the shipped files. Each case mutates a seed (bit flips, interesting integers over 1/2/4/8 bytes,
//! cut, duplicated and deleted ranges, splices from another seed, and for text formats numbers replaced by
//! huge, negative or non-finite ones, a BOM, quotes), writes it to a temporary file and calls the reader by its
//! path, as the binary would. A case fails when the reader panics, or when it allocates more than
//! [`PEAK_LIMIT`] at once (a size taken from the file and trusted): the counting allocator below refuses such
//! an allocation, which aborts the process, and the case's input is already saved under
//! `target/fuzz-current/` for reproduction. Errors are fine: they are the expected answer to garbage.
//!
//! In `cargo test` every target runs a fixed, seeded number of cases (deterministic). `scripts/fuzz.sh MINUTES`
//! runs the same targets for a bounded time each with fresh seeds (`ADAMESH_FUZZ_SECONDS`,
//! `ADAMESH_FUZZ_SEED`). Every crash found becomes a named regression case in `tests/fuzz/crashes/<target>/`,
//! replayed first by every run.
//!
//! The mutator is written here rather than taken from a crate: cargo-fuzz needs a nightly toolchain, and this
//! harness must run inside the stable `cargo test` that CI runs.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Largest single allocation a reader may make for one fuzz input.
const PEAK_LIMIT: usize = 512 << 20;

struct Bounded;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Bounded {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > PEAK_LIMIT {
            eprintln!(
                "fuzz: refused an allocation of {} bytes (input in target/fuzz-current/)",
                layout.size()
            );
            return std::ptr::null_mut();
        }
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > PEAK_LIMIT {
            eprintln!(
                "fuzz: refused a reallocation to {new_size} bytes (input in target/fuzz-current/)"
            );
            return std::ptr::null_mut();
        }
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Bounded = Bounded;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// xorshift64*: a small deterministic generator (the cases must replay from their seed).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

const INTERESTING: [u64; 12] = [
    0,
    1,
    0x7F,
    0x80,
    0xFF,
    0x7FFF,
    0xFFFF,
    0x7FFF_FFFF,
    0xFFFF_FFFF,
    0x1_0000_0000,
    0x7FFF_FFFF_FFFF_FFFF,
    u64::MAX,
];

const TEXT_NUMBERS: [&str; 10] = [
    "1e308",
    "-1e308",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "1e16",
    "-1",
    "99999999999999999999",
    "0",
];

fn mutate(rng: &mut Rng, seed: &[u8], other: &[u8], text: bool) -> Vec<u8> {
    let mut d = seed.to_vec();
    let rounds = 1 + rng.below(4);
    for _ in 0..rounds {
        let len = d.len();
        let op = rng.below(if text { 11 } else { 8 });
        match op {
            0 if len > 0 => {
                let i = rng.below(len);
                d[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                d[i] = INTERESTING[rng.below(5)] as u8;
            }
            2 => {
                // An interesting integer over 2, 4 or 8 bytes, little- or big-endian: sizes and counts.
                let w = [2usize, 4, 8][rng.below(3)];
                if len >= w {
                    let i = rng.below(len - w + 1);
                    let v = INTERESTING[rng.below(INTERESTING.len())];
                    let bytes = if rng.below(2) == 0 {
                        v.to_le_bytes()
                    } else {
                        v.to_be_bytes()
                    };
                    let src = if rng.below(2) == 0 {
                        &bytes[..w]
                    } else {
                        &bytes[8 - w..]
                    };
                    d[i..i + w].copy_from_slice(src);
                }
            }
            3 if len > 0 => d.truncate(rng.below(len)),
            4 if len > 1 => {
                let a = rng.below(len);
                let b = (a + 1 + rng.below(256)).min(len);
                let chunk = d[a..b].to_vec();
                let at = rng.below(len);
                for _ in 0..1 + rng.below(3) {
                    d.splice(at..at, chunk.iter().copied());
                }
            }
            5 if len > 1 => {
                let a = rng.below(len);
                let b = (a + 1 + rng.below(1024)).min(len);
                d.drain(a..b);
            }
            6 if !other.is_empty() && len > 0 => {
                let a = rng.below(other.len());
                let b = (a + 1 + rng.below(512)).min(other.len());
                let at = rng.below(len);
                d.splice(at..at, other[a..b].iter().copied());
            }
            7 if len > 0 => {
                let i = rng.below(len);
                d[i] = rng.next() as u8;
            }
            8 | 10 => {
                // A number in the text replaced by a hostile one; op 10 picks among the last 64 numbers (a
                // track's last timestamp, a trailing count: what sizes the output).
                let starts: Vec<usize> = (0..len)
                    .filter(|&i| {
                        d[i].is_ascii_digit() && (i == 0 || !d[i - 1].is_ascii_alphanumeric())
                    })
                    .collect();
                if !starts.is_empty() {
                    let from = if op == 10 { starts.len().saturating_sub(64) } else { 0 };
                    let a = starts[from + rng.below(starts.len() - from)];
                    let mut b = a;
                    while b < len && (d[b].is_ascii_digit() || d[b] == b'.' || d[b] == b'e') {
                        b += 1;
                    }
                    let n = TEXT_NUMBERS[rng.below(TEXT_NUMBERS.len())];
                    d.splice(a..b, n.bytes());
                }
            }
            9 => {
                let inserts: [&[u8]; 5] = [b"\xEF\xBB\xBF", b"\"", b",", b"\n", b"\"a,\"\"b\""];
                let s = inserts[rng.below(inserts.len())];
                let at = if rng.below(3) == 0 {
                    0
                } else {
                    rng.below(len + 1)
                };
                d.splice(at..at, s.iter().copied());
            }
            _ => {}
        }
    }
    d
}

struct Target {
    name: &'static str,
    /// File name the input is written as (the extension picks the format).
    file: &'static str,
    seeds: Vec<PathBuf>,
    text: bool,
    read: fn(&Path),
}

fn targets() -> Vec<Target> {
    let r = root();
    vec![
        Target {
            name: "wav",
            file: "input.wav",
            seeds: vec![
                r.join("assets/demo/demo.wav"),
                r.join("models/profiles/example.ref.wav"),
            ],
            text: false,
            read: |p| {
                let _ = adamesh::audio::wav::read_wav(p);
            },
        },
        Target {
            name: "container",
            file: "input.profile",
            seeds: vec![
                r.join("models/profiles/example.profile"),
                r.join("models/pose_styles.amdb"),
            ],
            text: false,
            read: |p| {
                let _ = adamesh::profile::Profile::read(p).map(|prof| prof.describe());
                let _ = adamesh::pose::StyleDb::load(p);
            },
        },
        Target {
            name: "manifest",
            file: "manifest.toml",
            seeds: vec![r.join("models/manifest.toml")],
            text: true,
            read: |p| {
                let _ = p.parent().map(adamesh::model::Manifest::load);
            },
        },
        Target {
            name: "config",
            file: "config.toml",
            seeds: vec![r.join("config/default.toml")],
            text: true,
            read: |p| {
                let _ = adamesh::config::Config::load(p);
            },
        },
        Target {
            name: "track_csv",
            file: "track.csv",
            seeds: vec![r.join("models/profiles/example.ref.csv")],
            text: true,
            read: |p| {
                let _ = adamesh::track::Track::read(p);
            },
        },
        Target {
            name: "track_jsonl",
            file: "track.jsonl",
            seeds: vec![r.join("models/profiles/default.ref.jsonl")],
            text: true,
            read: |p| {
                let _ = adamesh::track::Track::read(p);
            },
        },
        Target {
            name: "avatar",
            file: "head.amav",
            seeds: vec![r.join("assets/avatar/head.amav")],
            text: false,
            read: |p| {
                let _ = adamesh::viewer::Avatar::load(p);
            },
        },
    ]
}

/// Runs one input; Err(message) when the reader panicked.
fn run_case(t: &Target, dir: &Path, input: &[u8]) -> Result<(), String> {
    let path = dir.join(t.file);
    std::fs::write(&path, input).map_err(|e| e.to_string())?;
    // Saved before running: if the process aborts (a refused allocation), this is the input that did it.
    let current = root().join("target/fuzz-current");
    let _ = std::fs::create_dir_all(&current);
    let _ = std::fs::write(current.join(t.name), input);
    let read = t.read;
    std::panic::catch_unwind(|| read(&path)).map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "panic".into())
    })
}

fn crash_dir(t: &Target) -> PathBuf {
    root().join("tests/fuzz/crashes").join(t.name)
}

fn fuzz(t: &Target, cases: Option<usize>, budget: Duration, seed: u64) -> Vec<String> {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut failures = Vec::new();
    LARGEST.store(0, Ordering::Relaxed);
    // Regression cases first.
    if let Ok(rd) = std::fs::read_dir(crash_dir(t)) {
        let mut files: Vec<_> = rd.filter_map(|e| e.ok()).map(|e| e.path()).collect();
        files.sort();
        for f in files {
            let input = std::fs::read(&f).expect("crash file");
            if let Err(e) = run_case(t, dir.path(), &input) {
                failures.push(format!("{}: regression {}: {e}", t.name, f.display()));
            }
        }
    }
    let seeds: Vec<Vec<u8>> = t
        .seeds
        .iter()
        .map(|p| std::fs::read(p).unwrap_or_else(|e| panic!("seed {}: {e}", p.display())))
        .collect();
    for s in &seeds {
        if let Err(e) = run_case(t, dir.path(), s) {
            failures.push(format!("{}: an unmodified seed panics: {e}", t.name));
        }
    }
    let mut rng = Rng(seed | 1);
    let start = Instant::now();
    let mut n = 0usize;
    while cases.map_or(start.elapsed() < budget, |c| n < c) {
        let a = rng.below(seeds.len());
        let b = rng.below(seeds.len());
        let input = mutate(&mut rng, &seeds[a], &seeds[b], t.text);
        if let Err(e) = run_case(t, dir.path(), &input) {
            let _ = std::fs::create_dir_all(crash_dir(t));
            let saved = crash_dir(t).join(format!("seed{seed}-case{n}"));
            let _ = std::fs::write(&saved, &input);
            failures.push(format!(
                "{}: case {n} panicked: {e} (saved as {})",
                t.name,
                saved.display()
            ));
            if failures.len() > 20 {
                break;
            }
        }
        n += 1;
    }
    eprintln!(
        "fuzz {}: {n} cases in {:.1} s, largest allocation {} bytes",
        t.name,
        start.elapsed().as_secs_f64(),
        LARGEST.load(Ordering::Relaxed)
    );
    failures
}

#[test]
fn readers_survive_mutated_inputs() {
    let seconds: Option<f64> = std::env::var("ADAMESH_FUZZ_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok());
    let seed: u64 = std::env::var("ADAMESH_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0x5EED_1234);
    let only = std::env::var("ADAMESH_FUZZ_TARGET").ok();
    let mut failures = Vec::new();
    for t in targets() {
        if only.as_deref().is_some_and(|o| o != t.name) {
            continue;
        }
        let (cases, budget) = match seconds {
            Some(s) => (None, Duration::from_secs_f64(s)),
            None => (
                Some(if t.name == "container" { 40 } else { 150 }),
                Duration::ZERO,
            ),
        };
        failures.extend(fuzz(&t, cases, budget, seed));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
