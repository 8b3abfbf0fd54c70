//! `adamesh`: the command-line front end of the AdaMesh Live runtime: parses the command line, calls the
//! library and prints what it did.

use adamesh::audio::raw::RawFormat;
use adamesh::audio::{capture, MAX_RATE, MIN_RATE, MODEL_RATE};
use adamesh::config::Config;
use adamesh::live::{run_live, run_live_beside, LiveOptions, LiveReport, LiveSource};
use adamesh::pipeline::offline::{render_file, RenderRequest};
use adamesh::profile::create::CreateRequest;
use adamesh::profile::Profile;
use adamesh::sink::{open_file_sink, FrameSink};
use adamesh::viewer::{window, Avatar, WindowMode, WindowOptions};
use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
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
    /// Encoder lookahead in ms, multiple of 20, at most 1000 (overrides stream.lookahead_ms).
    #[arg(long, global = true, value_parser = clap::value_parser!(u32).range(0..=MAX_LOOKAHEAD_MS))]
    lookahead_ms: Option<u32>,
    /// Capture block (device period) to ask for in ms, 1..=50 (overrides audio.block_ms).
    #[arg(long, global = true, value_parser = clap::value_parser!(u32).range(1..=50))]
    block_ms: Option<u32>,
    /// Audio host for the microphone: auto, alsa, pulseaudio (overrides audio.host).
    #[arg(long, global = true)]
    audio_host: Option<adamesh::audio::host::AudioHost>,
    /// More log output (-v info, -vv debug).
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List audio input devices, per audio host (--probe: time each host's capture start).
    Devices(DevicesArgs),
    /// Render a speech file to an animation file, as fast as possible.
    Render(RenderArgs),
    /// Run live from a microphone (or a paced WAV file / raw PCM on stdin).
    Live(LiveArgs),
    /// Check the installation: ONNX Runtime library, models, audio devices, GPU adapter.
    Doctor,
    /// List and validate the models in models/manifest.toml.
    Models,
    /// Measure latency on this machine (microphone or a paced WAV file) and what the design buys; writes a JSON
    /// report and PNG plots.
    Bench(BenchArgs),
    /// Personal profiles: inspect them.
    Profile {
        #[command(subcommand)]
        action: ProfileCommand,
    },
    /// Serve many avatars: speech in and face frames out over a WebSocket (/v1/stream), a browser client at /,
    /// /healthz, /readyz, /metrics. SIGTERM or Ctrl-C drains.
    Serve(ServeArgs),
}

#[derive(Args)]
struct DevicesArgs {
    /// Open the device on each host and time it: open, first callback, callback period, xruns.
    #[arg(long)]
    probe: bool,
    /// The device to probe (substring of its name); default: each host's default input.
    #[arg(long, requires = "probe")]
    device: Option<String>,
    /// Seconds to listen after the first callback.
    #[arg(long, default_value_t = 1.0, requires = "probe", value_parser = probe_seconds)]
    seconds: f64,
    /// Print each probe as a JSON line.
    #[arg(long, requires = "probe")]
    json: bool,
    /// Sample rate, channels and sample format (i16, f32, ...) to ask of the device (default: its own).
    #[arg(long, requires = "probe", value_parser = clap::value_parser!(u32).range(i64::from(MIN_RATE)..=i64::from(MAX_RATE)))]
    rate: Option<u32>,
    #[arg(long, requires = "probe", value_parser = clap::value_parser!(u16).range(1..=i64::from(MAX_CHANNELS)))]
    channels: Option<u16>,
    #[arg(long, requires = "probe")]
    format: Option<String>,
}

/// `adamesh serve` (library: `adamesh::serve`; defaults in `ServeOptions::default`).
#[derive(Args)]
struct ServeArgs {
    /// Address to listen on (port 0 picks one; the address is printed).
    #[arg(long, default_value = "127.0.0.1:8750")]
    listen: std::net::SocketAddr,
    /// Sessions streaming at once; beyond it a session is refused (close 1013).
    #[arg(long, default_value_t = adamesh::serve::DEFAULT_CAPACITY)]
    capacity: usize,
    /// Bearer token clients must present (default: $ADAMESH_SERVE_TOKEN; neither = no token needed).
    #[arg(long)]
    token: Option<String>,
    /// Largest WebSocket message accepted, bytes (close 1009 beyond).
    #[arg(long, default_value_t = 256 * 1024)]
    max_message_bytes: usize,
    /// Longest session, seconds of audio and of wall time (close 1008 beyond).
    #[arg(long, default_value_t = 3600)]
    max_session_seconds: u64,
    /// Longest wait for a client's next message, seconds (close 1008 beyond).
    #[arg(long, default_value_t = 10)]
    idle_seconds: u64,
    /// Frames a client may leave unread before its new frames are dropped (counted).
    #[arg(long, default_value_t = 50)]
    queue_frames: usize,
    /// After SIGTERM, seconds running sessions may go on before they are cut (close 1001).
    #[arg(long, default_value_t = 30)]
    drain_seconds: u64,
    /// Pipelines loaded before /readyz reports ready (more load on demand, up to --capacity).
    #[arg(long, default_value_t = 2)]
    preload: usize,
    /// Folder whose *.profile files clients may name (default: <models>/profiles).
    #[arg(long)]
    profiles_dir: Option<PathBuf>,
    /// Kernel send buffer per session socket, bytes (0 = the system default).
    #[arg(long, default_value_t = 64 * 1024)]
    send_buffer_bytes: usize,
    /// three.js npm package folder for the browser client (default: tools/gltf-check/node_modules/three).
    #[arg(long)]
    web_vendor: Option<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    /// Input device (substring of its name); default: the system's default input.
    #[arg(long)]
    device: Option<String>,
    /// Play this WAV file in real time instead of a microphone.
    #[arg(long, conflicts_with = "device")]
    wav: Option<PathBuf>,
    /// Seconds of live measurement (default: 20 from a microphone, the whole file from --wav).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=3600))]
    seconds: Option<u64>,
    /// Folder for bench.json and the plots.
    #[arg(long, short, default_value = "out/bench-user")]
    out: PathBuf,
    /// Speech for the design comparisons (streaming, KV cache, int8).
    #[arg(long, default_value = "assets/demo/demo.wav")]
    design_wav: PathBuf,
    /// Runs per design comparison.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(5..=10000))]
    hops: u64,
}

#[derive(Args)]
struct RenderArgs {
    /// Input WAV (8/16/24/32-bit int or 32-bit float, any rate and channel count).
    speech: PathBuf,
    /// Output: .jsonl or .csv (LiveLink Face layout).
    #[arg(short, long, required_unless_present = "gltf")]
    output: Option<PathBuf>,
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
    /// Also write a glTF 2.0 take (.glb: the head, its 52 ARKit morph targets, the weights and head rotation
    /// animated) and the input audio beside it (take.glb -> take.wav).
    #[arg(long)]
    gltf: Option<PathBuf>,
    /// Run the models in the live pipeline's 40 ms windows (bit-identical to `live`) instead of 5 s
    /// batches (equal up to float rounding, many times faster).
    #[arg(long)]
    stream_windows: bool,
}

#[derive(Args)]
struct LiveArgs {
    /// Input device (substring of its name); default: the system's default input.
    #[arg(long)]
    device: Option<String>,
    /// Play this WAV file in real time instead of a microphone.
    #[arg(long, conflicts_with_all = ["device", "stdin"])]
    wav: Option<PathBuf>,
    /// Read raw PCM from stdin instead of a microphone.
    #[arg(long)]
    stdin: bool,
    /// Sample rate in Hz, 4000..=384000: of the raw PCM (--stdin, default 16000) or asked of the
    /// microphone (default: its own).
    #[arg(long, value_parser = clap::value_parser!(u32).range(i64::from(MIN_RATE)..=i64::from(MAX_RATE)))]
    rate: Option<u32>,
    /// Channels, 1..=32: of the raw PCM (--stdin, default 1) or asked of the microphone (default: its own).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=i64::from(MAX_CHANNELS)))]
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
    /// Stop after this many seconds (more than 0, at most one week).
    #[arg(long, value_parser = run_duration)]
    duration: Option<Duration>,
    /// Print latency p50/p99, late frames and CPU share once a second.
    #[arg(long)]
    stats: bool,
    /// Write the run's measurements as JSON here at the end.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Also record the run every N seconds (latency, late/held frames, worker CPU, memory) into the report's
    /// `intervals` list.
    #[arg(long, requires = "report", value_parser = clap::value_parser!(u64).range(1..=3600))]
    interval_seconds: Option<u64>,
    /// Also send every played-out frame over the VMC protocol (OSC/UDP) to HOST[:PORT] (default port 39540:
    /// VSeeFace, VNyan, VMagicMirror as a face-tracking "assistant"; 39539 for a Marionette such as EVMC4U).
    #[arg(long)]
    vmc: Option<String>,
    /// Expression names sent over VMC: arkit (the 52 perfect-sync clips, UpperCamelCase such as JawOpen),
    /// vrm0 (A I U E O Blink Blink_L Blink_R), vrm1 (aa ih ou ee oh blink blinkLeft blinkRight) or both
    /// (arkit and vrm0; a model with both sets moves its mouth twice).
    #[arg(long, default_value = "arkit", value_parser = clap::value_parser!(VmcNames))]
    vmc_blendshapes: VmcNames,
    /// The Head bone's local position sent over VMC: X,Y,Z in metres (Unity frame; your model's Head
    /// localPosition), or none to send the rotation alone (EVMC4U and VSeeFace need a position).
    #[arg(long, default_value = "0,0.1,0", value_parser = bone_position)]
    vmc_head_pos: BonePosition,
    /// Share of the head rotation the Neck bone carries over VMC, 0..=1 (0: the Head turns alone).
    #[arg(long, default_value = "0", value_parser = unit_share)]
    vmc_neck_share: f32,
    /// The Neck bone's local position (with --vmc-neck-share): X,Y,Z in metres or none.
    #[arg(long, default_value = "0,0.1,0", value_parser = bone_position)]
    vmc_neck_pos: BonePosition,
    /// Also send every played-out frame as Live Link Face packets (UDP) to HOST[:PORT] (default port 11111):
    /// Unreal's Live Link "Apple ARKit Face" source, as from the Live Link Face app.
    #[arg(long)]
    livelink: Option<String>,
    /// Subject name in the Live Link Face packets (1 to 255 bytes).
    #[arg(long, default_value = adamesh::sink::livelink::DEFAULT_SUBJECT)]
    livelink_subject: String,
    /// Also drive a VTube Studio model as a plugin of its WebSocket API at URL (default
    /// ws://127.0.0.1:8001): approve "AdaMesh Live" in VTS's popup once; the token is kept in
    /// ~/.config/adamesh/vtube-studio.json. Reconnects when VTS restarts.
    #[arg(long, value_name = "URL", num_args = 0..=1, value_parser = vts_url,
          default_missing_value = adamesh::sink::vtube_studio::DEFAULT_URL)]
    vtube_studio: Option<String>,
    /// While running, switch to the next of these profiles (comma-separated) every --cycle-seconds,
    /// cross-faded (e.g. to compare styles live).
    #[arg(long, value_delimiter = ',')]
    cycle_profiles: Vec<PathBuf>,
    /// Seconds between profile switches with --cycle-profiles, 0.5..=3600.
    #[arg(long, default_value = "10", value_parser = cycle_period)]
    cycle_seconds: Duration,
}

#[derive(Subcommand)]
enum ProfileCommand {
    /// Print what a profile holds (and check its checksums).
    Show { file: PathBuf },
    /// Make a profile from ~10 s of reference speech and its face track: the expression adaptation (MoLoRA on
    /// the bundled expression weights, about a minute on 2 cores) and the pose style (semantic-aware pose style
    /// matrix, nearest stored style by L1). --expression takes the adaptation from a toolkit profile instead.
    Create {
        /// Reference speech (WAV, any rate/channels).
        #[arg(long)]
        audio: PathBuf,
        /// Its face track: LiveLink Face CSV or the project's JSONL (head pose is what matters here).
        #[arg(long)]
        track: PathBuf,
        /// The toolkit's expression profile for the same person, stored together with the pose style
        /// (instead of adapting here).
        #[arg(long)]
        expression: Option<PathBuf>,
        /// Pre-trained expression weights to adapt (default: expression.weights.amdb in the models folder).
        #[arg(long, conflicts_with = "expression")]
        weights: Option<PathBuf>,
        /// Adaptation steps (the toolkit's default).
        #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u32).range(1..=2000))]
        steps: u32,
        /// Seconds of adaptation steps at most (the toolkit's `--time-limit`): the step that passes it is the last.
        #[arg(long, default_value_t = 60.0, value_parser = parse_time_limit)]
        time_limit: f64,
        /// Seed of the adaptation's crops, initial branches and dropout.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Profile name (default: the output file's stem).
        #[arg(long)]
        name: Option<String>,
        #[arg(short, long)]
        output: PathBuf,
    },
}

/// `profile create --time-limit`: finite, positive seconds.
fn parse_time_limit(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a positive number of seconds")),
    }
}

/// `--vmc-blendshapes`.
#[derive(Clone, Copy)]
struct VmcNames(adamesh::sink::vmc::BlendshapeNames);

impl std::str::FromStr for VmcNames {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        s.parse().map(VmcNames)
    }
}

/// `--vmc-head-pos` / `--vmc-neck-pos`: a position, or none.
#[derive(Clone, Copy)]
struct BonePosition(Option<[f32; 3]>);

fn bone_position(s: &str) -> Result<BonePosition, String> {
    adamesh::sink::vmc::parse_position(s).map(BonePosition)
}

/// A share in [0, 1].
fn unit_share(s: &str) -> Result<f32, String> {
    match s.trim().parse::<f32>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("expected a share from 0 to 1, not {s:?}")),
    }
}

/// The largest `--lookahead-ms` (the config's own bound on stream.lookahead_ms).
const MAX_LOOKAHEAD_MS: i64 = 1000;
/// The most channels `--channels` may name (raw PCM on stdin or asked of a microphone).
const MAX_CHANNELS: u16 = 32;
/// The longest `--duration`: one week.
const MAX_RUN_SECONDS: f64 = 7.0 * 24.0 * 3600.0;
/// The range of `--cycle-seconds`.
const CYCLE_SECONDS: std::ops::RangeInclusive<f64> = 0.5..=3600.0;

/// A number of seconds within `range` (finite, so `Duration::from_secs_f64` cannot panic on it); `what`
/// says the range in words for the error.
fn seconds_within(
    s: &str,
    range: std::ops::RangeInclusive<f64>,
    what: &str,
) -> Result<Duration, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("expected a number of seconds {what}, e.g. 30 or 2.5"))?;
    if !v.is_finite() || !range.contains(&v) {
        return Err(format!("must be a number of seconds {what}"));
    }
    let d = Duration::from_secs_f64(v);
    if d.is_zero() {
        return Err(format!("must be a number of seconds {what}"));
    }
    Ok(d)
}

/// `--duration`: more than 0 seconds, at most one week.
fn run_duration(s: &str) -> Result<Duration, String> {
    seconds_within(
        s,
        0.0..=MAX_RUN_SECONDS,
        &format!("more than 0 and at most {MAX_RUN_SECONDS} (one week)"),
    )
}

/// `--vtube-studio`: a `ws://HOST[:PORT]` URL.
fn vts_url(s: &str) -> Result<String, String> {
    adamesh::sink::vtube_studio::session::parse_endpoint(s).map(|_| s.to_string())
}

/// `--cycle-seconds`: 0.5..=3600.
fn cycle_period(s: &str) -> Result<Duration, String> {
    seconds_within(
        s,
        CYCLE_SECONDS,
        &format!("within {}..={}", CYCLE_SECONDS.start(), CYCLE_SECONDS.end()),
    )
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
    if let Some(h) = cli.audio_host {
        cfg.audio.host = h;
    }
    if let Some(b) = cli.block_ms {
        cfg.audio.block_ms = b;
    }
    if let Some(l) = cli.lookahead_ms {
        cfg.stream.lookahead_ms = l;
    }
    cfg.validate()?;
    Ok(cfg)
}

/// When the process started (`main`'s first line): start-up times are reported from it.
static STARTED: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();

fn main() {
    STARTED.get_or_init(Instant::now);
    // First, while this is the only thread (it sets an environment variable).
    skip_hopeless_wayland_probe();
    let cli = Cli::parse();
    // Still the only thread: the live window's CPU rasterizer (lavapipe) reads this when its device is made.
    if matches!(&cli.command, Command::Live(a) if !a.headless)
        && std::env::var_os("LP_NUM_THREADS").is_none()
    {
        std::env::set_var("LP_NUM_THREADS", LIVE_WINDOW_LP_THREADS);
    }
    let level = match cli.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level)).init();
    if let Err(e) = run(cli) {
        eprintln!("error: {}", adamesh::error::chain(e.as_ref()));
        std::process::exit(1);
    }
}

/// Mesa's Vulkan device-select layer looks for the GPU driving the display by connecting to Wayland first, even
/// on X11; where Wayland cannot be reached for lack of a usable XDG_RUNTIME_DIR, libwayland prints "error:
/// XDG_RUNTIME_DIR is invalid or not set in the environment." on every device enumeration (twice per window:
/// `live`, `doctor`). Then the probe can only fail, so the layer is switched off with its documented
/// `NODEVICE_SELECT=1` (unless the user set that or chose a device with `MESA_VK_DEVICE_SELECT`). Sessions with
/// XDG_RUNTIME_DIR (every desktop login), `WAYLAND_SOCKET` or an absolute `WAYLAND_DISPLAY` keep the layer.
fn skip_hopeless_wayland_probe() {
    let set = |k: &str| std::env::var_os(k).is_some_and(|v| !v.is_empty());
    let absolute = |k: &str| std::env::var_os(k).is_some_and(|v| Path::new(&v).is_absolute());
    let wayland_reachable =
        absolute("XDG_RUNTIME_DIR") || set("WAYLAND_SOCKET") || absolute("WAYLAND_DISPLAY");
    if !wayland_reachable && !set("NODEVICE_SELECT") && !set("MESA_VK_DEVICE_SELECT") {
        std::env::set_var("NODEVICE_SELECT", "1");
    }
}

fn run(cli: Cli) -> Result<()> {
    let cfg = load_config(&cli)?;
    match cli.command {
        Command::Devices(a) => devices(&cfg, &a),
        Command::Render(args) => render(&cfg, &args),
        Command::Live(args) => live(&cfg, &args),
        Command::Bench(args) => bench(&cfg, &args),
        Command::Doctor => doctor(&cfg),
        Command::Models => models(&cfg),
        Command::Serve(args) => serve(cfg, args),
        Command::Profile {
            action: ProfileCommand::Show { file },
        } => {
            print!("{}", Profile::read(&file)?.describe());
            Ok(())
        }
        Command::Profile {
            action:
                ProfileCommand::Create {
                    audio,
                    track,
                    expression,
                    weights,
                    steps,
                    time_limit,
                    seed,
                    name,
                    output,
                },
        } => profile_create(
            &cfg,
            &CreateRequest {
                audio: &audio,
                track: &track,
                expression: expression.as_deref(),
                adapt: &adamesh::adapt::train::AdaptOptions {
                    steps: steps as usize,
                    seed,
                    time_limit_s: time_limit,
                    ..Default::default()
                },
                weights: weights.as_deref(),
                name: name.as_deref(),
                output: &output,
            },
        ),
    }
}

fn serve(cfg: Config, a: ServeArgs) -> Result<()> {
    let opts = adamesh::serve::ServeOptions {
        listen: a.listen,
        capacity: a.capacity,
        max_connections: a.capacity * 2 + 16,
        token: a
            .token
            .or_else(|| std::env::var(adamesh::serve::TOKEN_ENV).ok())
            .filter(|t| !t.is_empty()),
        max_message_bytes: a.max_message_bytes,
        max_session: Duration::from_secs(a.max_session_seconds),
        idle: Duration::from_secs(a.idle_seconds),
        queue_frames: a.queue_frames,
        drain: Duration::from_secs(a.drain_seconds),
        preload: a.preload,
        profiles_dir: a.profiles_dir,
        send_buffer_bytes: (a.send_buffer_bytes > 0).then_some(a.send_buffer_bytes),
        web_vendor_dir: a.web_vendor,
    };
    let stop = Arc::new(AtomicBool::new(false));
    // The first SIGTERM / SIGINT drains; a second one while draining exits at once (status 1).
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register_conditional_shutdown(sig, 1, stop.clone())
            .and_then(|_| signal_hook::flag::register(sig, stop.clone()))
            .context("installing the signal handler")?;
    }
    let r = adamesh::serve::serve(opts, cfg, stop, |addr| {
        println!("adamesh serve: listening on http://{addr}");
    })?;
    println!(
        "adamesh serve: stopped after {} sessions ({} completed), {} frames sent, {} dropped",
        r.sessions_started, r.sessions_completed, r.frames_sent, r.frames_dropped
    );
    if r.sessions_left > 0 {
        bail!("{} sessions did not close in time", r.sessions_left);
    }
    Ok(())
}

fn render(cfg: &Config, a: &RenderArgs) -> Result<()> {
    let images = a.png_dir.is_some() || a.video.is_some();
    let keep_faces = images || a.gltf.is_some();
    // Checked before the render, not after it.
    let size = images.then(|| parse_size(&a.size)).transpose()?;
    let gltf_avatar = match &a.gltf {
        Some(_) => {
            let p = a.avatar.clone().unwrap_or_else(Avatar::default_path);
            Some(Avatar::load(&p).with_context(|| format!("loading {}", p.display()))?)
        }
        None => None,
    };
    let mut bar: Option<indicatif::ProgressBar> = None;
    let r = render_file(
        cfg,
        &RenderRequest {
            speech: &a.speech,
            output: a.output.as_deref(),
            keep_faces,
            stream_windows: a.stream_windows,
        },
        |done, total| {
            if a.quiet || total < PROGRESS_MIN_SECONDS {
                return;
            }
            bar.get_or_insert_with(|| progress_bar(total))
                .set_position((done * 1e3) as u64);
        },
    )?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    if let Some(w) = &r.audio_warning {
        eprintln!("warning: {w}");
    }
    if let (Some(p), false) = (&r.profile, a.quiet) {
        eprintln!("profile {} ({})", p.name, p.path.display());
    }
    eprintln!(
        "rendered {} frames ({:.2} s of audio at {} Hz, {} ch) in {:.2} s ({:.0}x real time) -> {}",
        r.frames,
        r.audio_seconds,
        r.sample_rate,
        r.channels,
        r.render_seconds,
        r.audio_seconds / r.render_seconds.max(1e-9),
        a.output
            .as_deref()
            .or(a.gltf.as_deref())
            .unwrap_or(Path::new("-"))
            .display()
    );
    if r.non_finite_outputs > 0 {
        eprintln!(
            "warning: the expression model produced {} non-finite values (replaced by 0)",
            r.non_finite_outputs
        );
    }
    if let (Some(glb), Some(avatar)) = (&a.gltf, &gltf_avatar) {
        let take = adamesh::gltf::Take {
            faces: &r.faces,
            fps: adamesh::frame::FPS,
            duration: r.audio_seconds,
        };
        let audio = adamesh::gltf::write_take(avatar, &take, glb, &a.speech)?;
        eprintln!("wrote {} (audio: {})", glb.display(), audio.display());
    }
    if let Some((w, h)) = size {
        let avatar = a.avatar.clone().unwrap_or_else(Avatar::default_path);
        let t = Instant::now();
        if let Some(dir) = &a.png_dir {
            let n = adamesh::video::write_png_sequence(&avatar, &r.faces, dir, w, h)?;
            eprintln!(
                "wrote {n} PNG frames to {} in {:.1} s",
                dir.display(),
                t.elapsed().as_secs_f64()
            );
        }
        if let Some(v) = &a.video {
            adamesh::video::write_video(&avatar, &r.faces, &a.speech, v, w, h)?;
            eprintln!(
                "wrote {} in {:.1} s",
                v.display(),
                t.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}

/// Renders shorter than this (seconds of audio) show no progress bar.
const PROGRESS_MIN_SECONDS: f64 = 20.0;

fn progress_bar(total_seconds: f64) -> indicatif::ProgressBar {
    let b = indicatif::ProgressBar::new((total_seconds * 1e3) as u64);
    b.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {percent}% {elapsed}/{duration}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    b
}

fn live(cfg: &Config, a: &LiveArgs) -> Result<()> {
    let source = live_source(a)?;
    let out = match (&a.output, a.headless) {
        (Some(o), _) => Some(o.clone()),
        (None, true) => Some(PathBuf::from("out/live.jsonl")),
        (None, false) => None,
    };
    let mut sinks: Vec<Box<dyn FrameSink + Send>> = Vec::new();
    if let Some(out) = &out {
        if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        sinks.push(open_file_sink(out, cfg.scheduler.fps)?);
    }
    if let Some(target) = &a.vmc {
        let options = adamesh::sink::vmc::VmcOptions {
            blendshapes: a.vmc_blendshapes.0,
            head_position: a.vmc_head_pos.0,
            neck_position: a.vmc_neck_pos.0,
            neck_share: a.vmc_neck_share,
        };
        let sink = adamesh::sink::vmc::VmcSink::connect(target, options)?;
        eprintln!("sending VMC (OSC/UDP) to {target}");
        sinks.push(Box::new(sink));
    }
    if let Some(target) = &a.livelink {
        let sink = adamesh::sink::livelink::LiveLinkFaceSink::connect(
            target,
            &a.livelink_subject,
            cfg.scheduler.fps,
        )?;
        eprintln!(
            "sending Live Link Face (UDP) to {target}, subject {}",
            a.livelink_subject
        );
        sinks.push(Box::new(sink));
    }
    if let Some(url) = &a.vtube_studio {
        use adamesh::sink::vtube_studio::{token::TokenStore, VtsSink};
        let sink = VtsSink::connect(url, TokenStore::new(TokenStore::default_path()))?;
        eprintln!("driving VTube Studio at {url} (plugin API)");
        sinks.push(Box::new(sink));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    ctrlc::set_handler(move || s2.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let opts = LiveOptions {
        duration: a.duration,
        stop,
        stats: a.stats || cfg.runtime.stats,
        profile_cycle: a.cycle_profiles.clone(),
        profile_period: Some(a.cycle_seconds),
        intervals: a
            .interval_seconds
            .map(|n| adamesh::live::intervals::IntervalLog::new(Duration::from_secs(n))),
    };
    let r = if a.headless {
        run_live(cfg, source, sinks, &opts)?
    } else {
        live_in_window(cfg, a, source, sinks, &opts)?
    };
    eprintln!("{}", r.summary());
    eprintln!("{}", r.stages.summary());
    if let Some(out) = &out {
        eprintln!("wrote {}", out.display());
    }
    if let Some(p) = &a.report {
        let mut json = serde_json::to_value(r)?;
        if let (Some(log), Some(obj)) = (&opts.intervals, json.as_object_mut()) {
            obj.insert("intervals".into(), serde_json::to_value(log.rows())?);
        }
        std::fs::write(p, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

fn bench(cfg: &Config, a: &BenchArgs) -> Result<()> {
    let source = match &a.wav {
        Some(w) => LiveSource::PacedWav(w.clone()),
        None => LiveSource::Microphone {
            device: a.device.clone(),
            request: capture::CaptureRequest::default(),
        },
    };
    let seconds = a.seconds.or(a.wav.is_none().then_some(20));
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    ctrlc::set_handler(move || s2.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    eprintln!(
        "bench: live measurement {} then the design comparisons (the machine's load shows in every figure: \
         run it idle)",
        seconds.map_or("until the file ends".to_string(), |s| format!("for {s} s"))
    );
    let opts = adamesh::bench::BenchOptions {
        duration: seconds.map(Duration::from_secs),
        out_dir: a.out.clone(),
        design_speech: a.design_wav.clone(),
        design: adamesh::bench::design::DesignOptions {
            hops: a.hops as usize,
            ..Default::default()
        },
        stop,
    };
    let r = adamesh::bench::run_bench(cfg, source, &opts)?;
    println!("{}", r.summary());
    println!("in {}", a.out.display());
    Ok(())
}

fn live_source(a: &LiveArgs) -> Result<LiveSource> {
    if let Some(w) = &a.wav {
        return Ok(LiveSource::PacedWav(w.clone()));
    }
    if a.stdin {
        return Ok(LiveSource::Stdin {
            rate: a.rate.unwrap_or(MODEL_RATE),
            channels: a.channels.unwrap_or(1),
            format: a
                .format
                .as_deref()
                .unwrap_or("s16le")
                .parse::<RawFormat>()?,
        });
    }
    Ok(LiveSource::Microphone {
        device: a.device.clone(),
        request: capture::CaptureRequest {
            sample_rate: a.rate,
            channels: a.channels,
            format: a
                .format
                .as_deref()
                .map(capture::parse_sample_format)
                .transpose()?,
        },
    })
}

/// The window owns the main thread; the live loop runs beside it. Closing the window stops the run; the run
/// ending (file or stdin source, --duration) closes the window.
/// The live window's render thread's niceness (and its CPU rasterizer threads'): the inference goes first.
const LIVE_WINDOW_NICE: i32 = 10;

/// lavapipe's rasterizer threads for the live window when LP_NUM_THREADS is unset: one, so that on two cores
/// the window never takes both from the inference.
const LIVE_WINDOW_LP_THREADS: &str = "1";

fn live_in_window(
    cfg: &Config,
    a: &LiveArgs,
    source: LiveSource,
    mut sinks: Vec<Box<dyn FrameSink + Send>>,
    opts: &LiveOptions,
) -> Result<LiveReport> {
    let avatar_path = a.avatar.clone().unwrap_or_else(Avatar::default_path);
    let avatar = Avatar::load(&avatar_path)
        .with_context(|| format!("loading the avatar {}", avatar_path.display()))?;
    let (sink, rx) = adamesh::sink::face_channel::face_channel();
    sinks.push(Box::new(sink));
    let mode = if a.overlay {
        WindowMode::Overlay
    } else if a.chroma_key {
        WindowMode::ChromaKey
    } else {
        WindowMode::Normal
    };
    let (report, shown) = run_live_beside(cfg, source, sinks, opts, |cell, done| {
        let wopts = WindowOptions {
            mode,
            hud: a.hud,
            stats: Some(cell),
            // The window must never starve the inference on a CPU rasterizer: draw only new faces (checked
            // 50 times a second), on a thread that yields the CPU.
            redraw_on_change: true,
            max_fps: 50.0,
            nice: LIVE_WINDOW_NICE,
            ..Default::default()
        };
        let opened = Instant::now();
        let r = window::run(avatar, wopts, window::latest_from(rx), move |handle| {
            std::thread::spawn(move || {
                let _ = done.recv();
                handle.stop();
            });
        });
        (r, opened)
    })?;
    let (shown, opened) = shown;
    let stats = shown.context("the avatar window")?;
    let since_start = STARTED
        .get()
        .map_or(0.0, |t| opened.saturating_duration_since(*t).as_secs_f64());
    let at = |offset: f64| {
        stats.first_present_ms.map_or("never".to_string(), |ms| {
            format!("{:.2} s", offset + ms as f64 / 1e3)
        })
    };
    eprintln!(
        "window: {} frames presented, {} skipped; first presented {} after the window started ({} after start: \
         the neutral face, before the models are ready; {})",
        stats.frames,
        stats.skipped,
        at(0.0),
        at(since_start),
        stats.startup.describe()
    );
    Ok(report)
}

fn profile_create(cfg: &Config, req: &CreateRequest) -> Result<()> {
    let t = Instant::now();
    // Ctrl-C stops the adaptation after its step; the profile is then not written (nor a temporary file left).
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    ctrlc::set_handler(move || s2.store(true, Ordering::SeqCst))
        .context("installing the Ctrl-C handler")?;
    let bar = indicatif::ProgressBar::new(req.adapt.steps as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "adapting {bar:30} step {pos}/{len} {msg} [{elapsed_precise}]",
        )?,
    );
    let mut on_step = |r: &adamesh::adapt::train::StepReport| {
        bar.set_position(r.step as u64);
        bar.set_message(format!("loss {:.4} (l1 {:.4})", r.parts.loss, r.parts.l1));
        !stop.load(Ordering::SeqCst)
    };
    let created = adamesh::profile::create::create(cfg, req, &mut on_step);
    bar.finish_and_clear();
    let created = created?;
    if let Some(w) = &created.audio_warning {
        eprintln!("warning: {w}");
    }
    eprintln!("{}", created.summary(req.output, t.elapsed().as_secs_f64()));
    Ok(())
}

fn devices(cfg: &Config, a: &DevicesArgs) -> Result<()> {
    if a.probe {
        return probe_devices(cfg, a);
    }
    for (host, list) in capture::list_input_devices(cfg.audio.host) {
        match list {
            Ok(list) if list.is_empty() => println!("{host}: no audio input devices"),
            Ok(list) => {
                println!("{host}:");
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
            }
            Err(e) => println!("{e}"),
        }
    }
    Ok(())
}

fn probe_devices(cfg: &Config, a: &DevicesArgs) -> Result<()> {
    use adamesh::audio::start_probe::probe_start;
    let device = a.device.as_deref().or(cfg.audio.device.as_deref());
    let request = capture::CaptureRequest {
        sample_rate: a.rate,
        channels: a.channels,
        format: a
            .format
            .as_deref()
            .map(capture::parse_sample_format)
            .transpose()?,
    };
    let mut failed = 0;
    for &host in cfg.audio.host.candidates() {
        let listen = Duration::from_secs_f64(a.seconds);
        let probe = probe_start(
            host,
            device,
            request,
            cfg.audio.block_ms,
            listen,
            Duration::from_secs(10),
        );
        match probe {
            Ok(p) if a.json => println!("{}", serde_json::to_string(&p)?),
            Ok(p) => println!("{}", p.summary()),
            Err(e) => {
                failed += 1;
                eprintln!("{host}: {e}");
            }
        }
    }
    if failed == cfg.audio.host.candidates().len() {
        bail!("no host could open the device");
    }
    Ok(())
}

/// `devices --seconds`: 0.1..=60.
fn probe_seconds(s: &str) -> Result<f64, String> {
    seconds_within(s, 0.1..=60.0, "within 0.1..=60").map(|d| d.as_secs_f64())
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
    for (host, list) in capture::list_input_devices(cfg.audio.host) {
        match list {
            Ok(list) if list.is_empty() => println!(
                "warn audio ({host}): no input devices (live mode needs a microphone; render works)"
            ),
            Ok(list) => {
                for d in list {
                    println!(
                        "ok   audio input ({host}): {}{}",
                        d.id,
                        if d.is_default { " (default)" } else { "" }
                    );
                }
            }
            Err(e) => println!("warn {e}"),
        }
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
    Ok(adamesh::model::check::check_bundle(&cfg.models.dir)?)
}

fn models(cfg: &Config) -> Result<()> {
    for l in check_models(cfg)? {
        println!("{l}");
    }
    Ok(())
}
