//! `adamesh`: the command-line front end of the AdaMesh Live runtime.

use adamesh::audio::raw::RawFormat;
use adamesh::audio::{capture, wav, MODEL_RATE};
use adamesh::config::Config;
use adamesh::frame::FaceState;
use adamesh::live::{run_live, run_live_with_stats, LiveOptions, LiveSource};
use adamesh::model::{manifest, Manifest, OnnxModel};
use adamesh::pipeline::{offline, Models, Pipeline};
use adamesh::sink::{open_file_sink, FrameSink};
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "adamesh",
    version,
    about = "AdaMesh Live: speech -> personalized 3D talking face, in real time"
)]
struct Cli {
    /// TOML config file with every setting (see config/default.toml).
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Models folder (overrides models.dir).
    #[arg(long, global = true)]
    models: Option<PathBuf>,
    /// Personal profile file, "none" or "default" (overrides models.profile).
    #[arg(long, global = true)]
    profile: Option<String>,
    /// Encoder lookahead in ms, multiple of 20 (overrides stream.lookahead_ms).
    #[arg(long, global = true)]
    lookahead_ms: Option<u32>,
    /// More log output (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List audio input devices.
    Devices,
    /// Render a speech file to an animation file, as fast as possible.
    Render {
        /// Input WAV (8/16/24/32-bit int or 32-bit float, any rate and channel count).
        speech: PathBuf,
        /// Output: .jsonl or .csv (LiveLink Face layout).
        #[arg(short, long)]
        output: PathBuf,
        /// No progress bar.
        #[arg(long)]
        quiet: bool,
        /// Also render the avatar to numbered PNG frames in this folder.
        #[arg(long)]
        png_dir: Option<PathBuf>,
        /// Also render the avatar to a video (H.264 + the input audio) through ffmpeg.
        #[arg(long)]
        video: Option<PathBuf>,
        /// Size of rendered frames, WIDTHxHEIGHT.
        #[arg(long, default_value = "640x480")]
        size: String,
        /// Avatar file (.amav).
        #[arg(long)]
        avatar: Option<PathBuf>,
        /// Run the models in the live pipeline's 40 ms windows (bit-identical to `live`) instead of 5 s
        /// batches (equal up to float rounding, many times faster).
        #[arg(long)]
        stream_windows: bool,
    },
    /// Run live from a microphone (or a paced WAV file / raw PCM on stdin).
    Live {
        /// Input device (substring of its name); default: the system's default input.
        #[arg(long)]
        device: Option<String>,
        /// Play this WAV file in real time instead of a microphone.
        #[arg(long, conflicts_with_all = ["device", "stdin"])]
        wav: Option<PathBuf>,
        /// Read raw PCM from stdin instead of a microphone.
        #[arg(long)]
        stdin: bool,
        /// Sample rate: of the raw PCM (--stdin, default 16000) or asked of the microphone (default: its own).
        #[arg(long)]
        rate: Option<u32>,
        /// Channels: of the raw PCM (--stdin, default 1) or asked of the microphone (default: its own).
        #[arg(long)]
        channels: Option<u16>,
        /// Sample format: raw PCM s16le|f32le (--stdin, default s16le) or asked of the microphone
        /// (i16, f32, ...; default: its own).
        #[arg(long)]
        format: Option<String>,
        /// No window: write frames to --output.
        #[arg(long)]
        headless: bool,
        /// Window as an overlay: transparent background, no decorations, always on top.
        #[arg(long, conflicts_with = "chroma_key")]
        overlay: bool,
        /// Window with a pure green background for chroma keying.
        #[arg(long)]
        chroma_key: bool,
        /// Show the HUD (fps, capture->shown latency p50/p99, late frames) from the start; key H toggles it.
        #[arg(long, conflicts_with = "headless")]
        hud: bool,
        /// Avatar file (.amav) for the window.
        #[arg(long)]
        avatar: Option<PathBuf>,
        /// Output file (.jsonl or .csv) for the played-out frames.
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// Print latency p50/p99, late frames and CPU share once a second.
        #[arg(long)]
        stats: bool,
        /// Write the run's measurements as JSON here at the end.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Also send every played-out frame over the VMC protocol (OSC/UDP) to HOST[:PORT] (default port 39540:
        /// VSeeFace, VNyan, VMagicMirror as a face-tracking "assistant"; 39539 for a Marionette such as EVMC4U).
        #[arg(long)]
        vmc: Option<String>,
        /// While running, switch to the next of these profiles (comma-separated) every --cycle-seconds,
        /// cross-faded (e.g. to compare styles live).
        #[arg(long, value_delimiter = ',')]
        cycle_profiles: Vec<PathBuf>,
        #[arg(long, default_value_t = 10.0)]
        cycle_seconds: f64,
    },
    /// Check the installation: ONNX Runtime library, models, audio devices, GPU adapter.
    Doctor,
    /// List and validate the models in models/manifest.toml.
    Models,
    /// Personal profiles: inspect them.
    Profile {
        #[command(subcommand)]
        action: ProfileCommand,
    },
}

#[derive(Subcommand)]
enum ProfileCommand {
    /// Print what a profile holds (and check its checksums).
    Show { file: PathBuf },
    /// Make a profile from ~10 s of reference speech and its face track: the pose style is retrieved here
    /// (semantic-aware pose style matrix, nearest stored style by L1); the expression adaptation comes from
    /// the toolkit (`python -m adamesh_train.expression adapt ... --out me.expr.profile`) via --expression.
    Create {
        /// Reference speech (WAV, any rate/channels).
        #[arg(long)]
        audio: PathBuf,
        /// Its face track: LiveLink Face CSV or the project's JSONL (head pose is what matters here).
        #[arg(long)]
        track: PathBuf,
        /// The toolkit's expression profile for the same person, stored together with the pose style.
        #[arg(long)]
        expression: Option<PathBuf>,
        /// Profile name (default: the output file's stem).
        #[arg(long)]
        name: Option<String>,
        #[arg(short, long)]
        output: PathBuf,
    },
}

fn load_config(cli: &Cli) -> Result<Config> {
    let mut cfg = match &cli.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    if let Some(m) = &cli.models {
        cfg.models.dir = m.clone();
    }
    if let Some(p) = &cli.profile {
        cfg.models.profile = p.clone();
    }
    if let Some(l) = cli.lookahead_ms {
        cfg.stream.lookahead_ms = l;
    }
    cfg.validate()?;
    Ok(cfg)
}

fn main() {
    let cli = Cli::parse();
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level)).init();
    if let Err(e) = run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    let cfg = load_config(&cli)?;
    match &cli.command {
        Command::Devices => devices(),
        Command::Render {
            speech,
            output,
            quiet,
            png_dir,
            video,
            size,
            avatar,
            stream_windows,
        } => {
            let faces = render(
                &cfg,
                speech,
                output,
                *quiet,
                png_dir.is_some() || video.is_some(),
                *stream_windows,
            )?;
            if png_dir.is_some() || video.is_some() {
                let (w, h) = parse_size(size)?;
                let avatar = avatar
                    .clone()
                    .unwrap_or_else(adamesh::viewer::Avatar::default_path);
                let t = Instant::now();
                if let Some(dir) = png_dir {
                    let n = adamesh::video::write_png_sequence(&avatar, &faces, dir, w, h)?;
                    eprintln!(
                        "wrote {n} PNG frames to {} in {:.1} s",
                        dir.display(),
                        t.elapsed().as_secs_f64()
                    );
                }
                if let Some(v) = video {
                    adamesh::video::write_video(&avatar, &faces, speech, v, w, h)?;
                    eprintln!(
                        "wrote {} in {:.1} s",
                        v.display(),
                        t.elapsed().as_secs_f64()
                    );
                }
            }
            Ok(())
        }
        Command::Live {
            device,
            wav,
            stdin,
            rate,
            channels,
            format,
            headless,
            overlay,
            chroma_key,
            hud,
            cycle_profiles,
            cycle_seconds,
            vmc,
            avatar,
            output,
            duration,
            stats,
            report,
        } => {
            let source = if let Some(w) = wav {
                let audio = wav::read_wav(w)?;
                if !audio.report.is_clean() {
                    eprintln!("warning: {}: {}", w.display(), audio.report.describe());
                }
                LiveSource::PacedAudio(audio)
            } else if *stdin {
                LiveSource::Stdin {
                    rate: rate.unwrap_or(16000),
                    channels: channels.unwrap_or(1),
                    format: format.as_deref().unwrap_or("s16le").parse::<RawFormat>()?,
                }
            } else {
                LiveSource::Microphone {
                    device: device.clone(),
                    request: capture::CaptureRequest {
                        sample_rate: *rate,
                        channels: *channels,
                        format: format
                            .as_deref()
                            .map(capture::parse_sample_format)
                            .transpose()?,
                    },
                }
            };
            let out = match (output, headless) {
                (Some(o), _) => Some(o.clone()),
                (None, true) => Some(PathBuf::from("out/live.jsonl")),
                (None, false) => None,
            };
            let mut sinks: Vec<Box<dyn FrameSink + Send>> = Vec::new();
            if let Some(out) = &out {
                if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("creating {}", dir.display()))?;
                }
                sinks.push(open_file_sink(out, cfg.scheduler.fps)?);
            }
            if let Some(target) = vmc {
                let sink = adamesh::sink::vmc::VmcSink::connect(target)?;
                eprintln!("sending VMC (OSC/UDP) to {target}");
                sinks.push(Box::new(sink));
            }
            let window = if *headless {
                None
            } else {
                let avatar_path = avatar
                    .clone()
                    .unwrap_or_else(adamesh::viewer::Avatar::default_path);
                let avatar = adamesh::viewer::Avatar::load(&avatar_path)
                    .with_context(|| format!("loading the avatar {}", avatar_path.display()))?;
                let (sink, rx) = adamesh::sink::face_channel::face_channel();
                sinks.push(Box::new(sink));
                let mode = if *overlay {
                    adamesh::viewer::WindowMode::Overlay
                } else if *chroma_key {
                    adamesh::viewer::WindowMode::ChromaKey
                } else {
                    adamesh::viewer::WindowMode::Normal
                };
                Some((avatar, mode, rx))
            };
            let stop = Arc::new(AtomicBool::new(false));
            let s2 = stop.clone();
            ctrlc::set_handler(move || s2.store(true, Ordering::SeqCst))
                .context("installing the Ctrl-C handler")?;
            let opts = LiveOptions {
                duration: duration.map(Duration::from_secs_f64),
                stop,
                stats: *stats || cfg.runtime.stats,
                profile_cycle: cycle_profiles.clone(),
                profile_period: Some(Duration::from_secs_f64(cycle_seconds.max(0.5))),
            };
            let r = match window {
                None => run_live(&cfg, source, sinks, &opts)?,
                Some((avatar, mode, rx)) => {
                    // The window owns the main thread; the live loop runs beside it. Closing the window stops
                    // the run; the run ending (file or stdin source, --duration) closes the window.
                    let (done_tx, done_rx) = crossbeam_channel::bounded::<()>(1);
                    let live_cfg = cfg.clone();
                    let live_stop = opts.stop.clone();
                    let live_opts = LiveOptions {
                        duration: opts.duration,
                        stop: opts.stop.clone(),
                        stats: opts.stats,
                        profile_cycle: opts.profile_cycle.clone(),
                        profile_period: opts.profile_period,
                    };
                    let hud_stats = adamesh::viewer::LiveStatsCell::new();
                    let live_stats = hud_stats.clone();
                    let live = std::thread::Builder::new()
                        .name("adamesh-live".into())
                        .spawn(move || {
                            let r = run_live_with_stats(
                                &live_cfg,
                                source,
                                sinks,
                                &live_opts,
                                Some(live_stats),
                            );
                            let _ = done_tx.send(());
                            r
                        })
                        .context("starting the live thread")?;
                    let wopts = adamesh::viewer::WindowOptions {
                        mode,
                        hud: *hud,
                        stats: Some(hud_stats),
                        ..Default::default()
                    };
                    let shown = adamesh::viewer::window::run(
                        avatar,
                        wopts,
                        adamesh::viewer::window::latest_from(rx),
                        move |handle| {
                            std::thread::spawn(move || {
                                let _ = done_rx.recv();
                                handle.stop();
                            });
                        },
                    );
                    live_stop.store(true, Ordering::SeqCst);
                    let r = live
                        .join()
                        .map_err(|_| anyhow::anyhow!("the live thread panicked"))??;
                    let stats = shown.context("the avatar window")?;
                    eprintln!(
                        "window: {} frames presented, {} skipped",
                        stats.frames, stats.skipped
                    );
                    r
                }
            };
            eprintln!(
                "live: {} frames shown ({} held, {} late, {} dropped, {} skipped) in {:.1} s; capture->ready latency p50 {} p99 {} (algorithmic {:.0} ms, playout delay {:.0} ms); shown latency p99 {}; jitter p99 {}; worker cpu {:.1}%; first frame after {} (models ready {:.2} s, first audio {})",
                r.scheduler.emitted,
                r.scheduler.held,
                r.scheduler.late,
                r.scheduler.dropped + r.frames_dropped_by_worker,
                r.scheduler.skipped,
                r.wall_seconds,
                fmt_ms(r.ready_p50_ms),
                fmt_ms(r.ready_p99_ms),
                r.algorithmic_latency_ms,
                r.playout_delay_ms,
                fmt_ms(r.display_p99_ms),
                fmt_ms(r.jitter_p99_ms),
                r.worker_cpu_share * 100.0,
                r.first_frame_seconds.map_or("-".into(), |s| format!("{s:.2} s")),
                r.models_ready_seconds,
                r.first_audio_seconds.map_or("-".into(), |s| format!("{s:.2} s")),
            );
            if let Some(out) = &out {
                eprintln!("wrote {}", out.display());
            }
            if let Some(p) = report {
                let j = serde_json::json!({
                    "frames_shown": r.scheduler.emitted,
                    "held": r.scheduler.held,
                    "late": r.scheduler.late,
                    "dropped": r.scheduler.dropped + r.frames_dropped_by_worker,
                    "skipped": r.scheduler.skipped,
                    "frames_from_worker": r.frames_from_worker,
                    "ready_p50_ms": r.ready_p50_ms,
                    "ready_p99_ms": r.ready_p99_ms,
                    "compute_p99_ms": r.compute_p99_ms,
                    "algorithmic_latency_ms": r.algorithmic_latency_ms,
                    "playout_delay_ms": r.playout_delay_ms,
                    "display_p50_ms": r.display_p50_ms,
                    "display_p99_ms": r.display_p99_ms,
                    "jitter_p99_ms": r.jitter_p99_ms,
                    "worker_cpu_share": r.worker_cpu_share,
                    "audio_dropped_full": r.audio_dropped_full,
                    "audio_dropped_backlog": r.audio_dropped_backlog,
                    "first_frame_seconds": r.first_frame_seconds,
                    "first_audio_seconds": r.first_audio_seconds,
                    "models_ready_seconds": r.models_ready_seconds,
                    "wall_seconds": r.wall_seconds,
                    "device_reopens": r.device_reopens,
                    "sink_dropped": r.sink_dropped,
                    "worker_recoveries": r.worker_recoveries,
                    "backlog_resyncs": r.backlog_resyncs,
                });
                std::fs::write(p, serde_json::to_string_pretty(&j)?)
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            Ok(())
        }
        Command::Doctor => doctor(&cfg),
        Command::Models => models(&cfg),
        Command::Profile { action } => match action {
            ProfileCommand::Show { file } => {
                let p = adamesh::profile::Profile::read(file)?;
                print!("{}", p.describe());
                Ok(())
            }
            ProfileCommand::Create {
                audio,
                track,
                expression,
                name,
                output,
            } => profile_create(
                &cfg,
                audio,
                track,
                expression.as_deref(),
                name.as_deref(),
                output,
            ),
        },
    }
}

fn fmt_ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.1} ms"))
}

fn devices() -> Result<()> {
    let list = capture::list_input_devices()?;
    if list.is_empty() {
        println!("no audio input devices");
    }
    for d in list {
        println!(
            "{} {}  [{}]  {}",
            if d.is_default { "*" } else { " " },
            d.id,
            d.description,
            d.default_config
                .unwrap_or_else(|| "no default config".into())
        );
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| anyhow::anyhow!("--size {s:?}: expected WIDTHxHEIGHT, e.g. 640x480"))?;
    let (w, h): (u32, u32) = (
        w.parse()
            .with_context(|| format!("--size {s:?}: bad width"))?,
        h.parse()
            .with_context(|| format!("--size {s:?}: bad height"))?,
    );
    if !(16..=4096).contains(&w) || !(16..=4096).contains(&h) {
        bail!("--size {s:?}: width and height must be within 16..=4096");
    }
    Ok((w, h))
}

/// Renders `speech` to `output`; returns the faces when `keep` (for video/PNG output).
fn render(
    cfg: &Config,
    speech: &Path,
    output: &Path,
    quiet: bool,
    keep: bool,
    stream_windows: bool,
) -> Result<Vec<FaceState>> {
    let audio = wav::read_wav(speech)?;
    if !audio.report.is_clean() {
        eprintln!("warning: {}: {}", speech.display(), audio.report.describe());
    }
    let mono = audio.to_mono();
    let models = Models::load(&cfg.models.dir, cfg.runtime.intra_threads)
        .with_context(|| format!("loading the models in {}", cfg.models.dir.display()))?;
    let mut pipeline = if stream_windows {
        Pipeline::new(models, audio.sample_rate, &cfg.stream)?
    } else {
        Pipeline::offline(models, audio.sample_rate, &cfg.stream)?
    };
    pipeline.configure_pose(&cfg.pose);
    if let Some(path) = adamesh::pipeline::resolve_profile(&cfg.models.dir, &cfg.models.profile)? {
        let name = pipeline
            .apply_profile_file(&path, cfg.runtime.intra_threads)
            .with_context(|| format!("profile {}", path.display()))?;
        if !quiet {
            eprintln!("profile {name} ({})", path.display());
        }
    }
    if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut sink = open_file_sink(output, 25.0)?;
    let bar = if quiet || audio.duration_seconds() < 20.0 {
        indicatif::ProgressBar::hidden()
    } else {
        let b = indicatif::ProgressBar::new(mono.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {percent}% {elapsed}/{duration}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    };
    let t = Instant::now();
    let mut faces = Vec::new();
    let frames = offline::render_mono(
        &mut pipeline,
        &mono,
        audio.sample_rate as usize,
        |f| {
            if keep {
                faces.push(f.face);
            }
            sink.write(f).map_err(Into::into)
        },
        |done, _| bar.set_position(done as u64),
    )?;
    sink.finish()?;
    bar.finish_and_clear();
    let wall = t.elapsed().as_secs_f64();
    let dur = audio.duration_seconds();
    eprintln!(
        "rendered {frames} frames ({dur:.2} s of audio at {} Hz, {} ch) in {wall:.2} s ({:.0}x real time) -> {}",
        audio.sample_rate,
        audio.channels,
        dur / wall.max(1e-9),
        output.display()
    );
    if pipeline.non_finite_outputs() > 0 {
        eprintln!(
            "warning: the expression model produced {} non-finite values (replaced by 0)",
            pipeline.non_finite_outputs()
        );
    }
    Ok(faces)
}

fn profile_create(
    cfg: &Config,
    audio: &Path,
    track: &Path,
    expression: Option<&Path>,
    name: Option<&str>,
    output: &Path,
) -> Result<()> {
    use adamesh::audio::resample::StreamResampler;
    let t = Instant::now();
    let a = wav::read_wav(audio)?;
    if !a.report.is_clean() {
        eprintln!("warning: {}: {}", audio.display(), a.report.describe());
    }
    let mono = a.to_mono();
    let mut r = StreamResampler::new(a.sample_rate, MODEL_RATE)?;
    let mut s16 = Vec::with_capacity(mono.len() * 16000 / a.sample_rate as usize + 1024);
    r.push(&mono, &mut s16)?;
    r.finish(&mut s16)?;
    let tr = adamesh::track::Track::read(track)?;
    let expr = match expression {
        Some(p) => {
            let prof = adamesh::profile::Profile::read(p)?;
            if !prof.has_expression() {
                bail!("{}: holds no expression adaptation", p.display());
            }
            let m = Manifest::load(&cfg.models.dir)?;
            if let (Some(want), Some(e)) = (
                prof.container.meta_str("base_model_sha256"),
                m.entry(adamesh::model::Role::Expression),
            ) {
                if !want.eq_ignore_ascii_case(&e.sha256) {
                    bail!(
                        "{} was adapted from expression model {want}, but {} lists {}; adapt it again",
                        p.display(),
                        cfg.models.dir.join("manifest.toml").display(),
                        e.sha256
                    );
                }
            }
            Some(prof)
        }
        None => None,
    };
    let ret = adamesh::pose::reference::retrieve_pose_style(
        &cfg.models.dir,
        &s16,
        &tr,
        cfg.runtime.intra_threads,
    )?;
    let name = name.map(str::to_string).unwrap_or_else(|| {
        output
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "profile".into())
    });
    let mut meta = serde_json::Map::new();
    meta.insert("pose_db_sha256".into(), ret.db_sha256.clone().into());
    meta.insert(
        "pose_distance".into(),
        ret.distance.map_or(serde_json::Value::Null, Into::into),
    );
    meta.insert(
        "pose_score".into(),
        ret.score.map_or(serde_json::Value::Null, Into::into),
    );
    meta.insert("pose_retrieval".into(), ret.rule.into());
    meta.insert("pose_reference_codes".into(), ret.codes.into());
    meta.insert(
        "created_by".into(),
        format!("adamesh {} profile create", env!("CARGO_PKG_VERSION")).into(),
    );
    if let Some(dir) = output.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    adamesh::profile::Profile::write_combined(
        output,
        &name,
        expr.as_ref(),
        &ret.style,
        ret.dz,
        meta,
    )?;
    eprintln!(
        "profile {name} -> {}: pose style = database entry {} of {}{} (rule {}, matrix L1 {}, score {}), from {} codes \
         over {} of 512 clusters; expression: {}; {:.2} s",
        output.display(),
        ret.style.index,
        ret.db_entries,
        ret.family.map(|f| format!(", family {f}")).unwrap_or_default(),
        ret.rule,
        ret.distance.map_or("n/a".into(), |d| format!("{d:.3}")),
        ret.score.map_or("n/a".into(), |d| format!("{d:.3}")),
        ret.codes,
        ret.style.clusters.len(),
        if expr.is_some() { "from the toolkit profile" } else { "none (neutral)" },
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

fn doctor(cfg: &Config) -> Result<()> {
    let mut problems = 0;
    match adamesh::model::runtime::environment() {
        Ok(_) => println!(
            "ok   ONNX Runtime: {}",
            adamesh::model::runtime::loaded_library()
                .map_or("?".into(), |p| p.display().to_string())
        ),
        Err(e) => {
            problems += 1;
            println!("FAIL ONNX Runtime: {e}");
        }
    }
    match check_models(cfg) {
        Ok(lines) => lines.iter().for_each(|l| println!("ok   {l}")),
        Err(e) => {
            problems += 1;
            println!("FAIL models: {e:#}");
        }
    }
    match capture::list_input_devices() {
        Ok(list) if list.is_empty() => {
            println!("warn audio: no input devices (live mode needs a microphone; render works)")
        }
        Ok(list) => {
            for d in list {
                println!(
                    "ok   audio input: {}{}",
                    d.id,
                    if d.is_default { " (default)" } else { "" }
                );
            }
        }
        Err(e) => println!("warn audio: {e}"),
    }
    let instance = wgpu::Instance::default();
    let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    if adapters.is_empty() {
        println!("warn GPU adapter: none (install mesa-vulkan-drivers for lavapipe)");
    }
    for a in adapters {
        let i = a.get_info();
        println!(
            "ok   GPU adapter: {} ({:?}, {:?})",
            i.name, i.backend, i.device_type
        );
    }
    if problems > 0 {
        bail!("{problems} problem(s) found");
    }
    Ok(())
}

fn check_models(cfg: &Config) -> Result<Vec<String>> {
    let m = Manifest::load(&cfg.models.dir)?;
    let mut lines = Vec::new();
    for e in &m.models {
        let path = m.dir.join(&e.file);
        manifest::verify_file(&path, e.bytes, &e.sha256)?;
        if !e.role.is_onnx() {
            let what = match e.role {
                adamesh::model::Role::Profile => adamesh::profile::Profile::read(&path)
                    .map(|p| format!("profile {}", p.name()))
                    .map_err(anyhow::Error::from)?,
                adamesh::model::Role::PoseStyles => adamesh::pose::StyleDb::load(&path)
                    .map(|d| {
                        format!(
                            "{} pose styles, latent width {}, embedding width {}",
                            d.len(),
                            d.dz,
                            d.style_dim
                        )
                    })
                    .map_err(anyhow::Error::from)?,
                _ => adamesh::pose::style::read_npy_f32_2d(&path)
                    .map(|(k, d, _)| format!("{k} centroids of width {d}"))
                    .map_err(anyhow::Error::from)?,
            };
            lines.push(format!(
                "{} {} ({} bytes, sha256 ok): {what}",
                e.role,
                path.display(),
                e.bytes
            ));
            continue;
        }
        let model = OnnxModel::load(&path, Some(e.role), 1)?;
        let i = &model.info;
        lines.push(format!(
            "{} {} ({} bytes, sha256 ok): version {}, {} Hz frames, feature_dim {}, context {}, lookahead {}",
            e.role, path.display(), e.bytes, i.version, i.frame_rate, i.feature_dim, i.context, i.lookahead
        ));
    }
    if m.models.is_empty() {
        bail!(
            "{} lists no models",
            m.dir.join(manifest::MANIFEST_FILE).display()
        );
    }
    let loaded = Models::load(&cfg.models.dir, 1)?;
    lines.push(format!(
        "models in {} fit together (16 kHz -> {MODEL_RATE} Hz input); encoder {}; pose adapter {}",
        cfg.models.dir.display(),
        if loaded.encoder_split.is_some() {
            "incremental (split graphs)"
        } else {
            "whole-window"
        },
        if loaded.pose.is_some() {
            "on"
        } else {
            "absent (still head)"
        }
    ));
    Ok(lines)
}

fn models(cfg: &Config) -> Result<()> {
    for l in check_models(cfg)? {
        println!("{l}");
    }
    Ok(())
}
