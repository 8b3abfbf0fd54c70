//! Microphone capture through cpal: any device, rate, channel count and sample format.
//!
//! The data callback only converts, downmixes and pushes into the [`super::ring`] SPSC ring (see there for the
//! overflow policy). The error callback records the error kind in an atomic; the live runner polls it and
//! reopens the device when it vanished, keeping the pipeline's state.

use super::host::{self, AudioHost, HostKind};
use super::ring::{capture_ring, CaptureConsumer, CaptureProducer};
use crate::clock::{Clock, MonotonicClock};
use crate::error::AudioError;
use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, SampleFormat, SizedSample};
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// One input device as listed by `adamesh devices`.
#[derive(Debug, Clone)]
pub struct InputDeviceInfo {
    /// The host that lists it.
    pub host: HostKind,
    pub id: String,
    pub description: String,
    /// The host's default input.
    pub is_default: bool,
    pub default_config: Option<String>,
}

/// Lists the input devices of one host.
pub fn list_input_devices_of(kind: HostKind) -> Result<Vec<InputDeviceInfo>, AudioError> {
    let host = kind.open()?;
    let default_id = host.default_input_device().map(|d| host::id_of(&d));
    let mut out = Vec::new();
    for d in host::input_devices(&host, kind)? {
        let id = host::id_of(&d);
        let default_config = d.default_input_config().ok().map(|c| {
            format!(
                "{} Hz, {} ch, {:?}",
                c.sample_rate(),
                c.channels(),
                c.sample_format()
            )
        });
        out.push(InputDeviceInfo {
            host: kind,
            is_default: default_id.as_deref() == Some(id.as_str()),
            description: host::description_of(&d),
            id,
            default_config,
        });
    }
    Ok(out)
}

/// Lists the input devices of every host `choice` allows (auto: all of them), host by host; a host that is not
/// there (no PulseAudio server) gives its error in place of its list.
pub fn list_input_devices(
    choice: AudioHost,
) -> Vec<(HostKind, Result<Vec<InputDeviceInfo>, AudioError>)> {
    choice
        .candidates()
        .iter()
        .map(|&k| (k, list_input_devices_of(k)))
        .collect()
}

/// What to ask of the device; None = the device's default.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CaptureRequest {
    pub sample_rate: Option<u32>,
    pub channels: Option<u16>,
    pub format: Option<SampleFormat>,
}

/// Parses a sample format name: i8, i16, i24, i32, u8, u16, f32, f64.
pub fn parse_sample_format(s: &str) -> Result<SampleFormat, AudioError> {
    Ok(match s.to_ascii_lowercase().as_str() {
        "i8" => SampleFormat::I8,
        "i16" | "s16" => SampleFormat::I16,
        "i24" => SampleFormat::I24,
        "i32" => SampleFormat::I32,
        "u8" => SampleFormat::U8,
        "u16" => SampleFormat::U16,
        "f32" => SampleFormat::F32,
        "f64" => SampleFormat::F64,
        other => {
            return Err(AudioError::Device {
                name: "(config)".into(),
                reason: format!(
                    "unknown sample format {other:?} (i8, i16, i24, i32, u8, u16, f32, f64)"
                ),
            })
        }
    })
}

fn pick_config(
    device: &cpal::Device,
    req: CaptureRequest,
    dev_err: &dyn Fn(String) -> AudioError,
) -> Result<cpal::SupportedStreamConfig, AudioError> {
    let default = device
        .default_input_config()
        .map_err(|e| dev_err(format!("no usable input configuration: {e}")))?;
    if req == CaptureRequest::default() {
        return Ok(default);
    }
    let rate = req.sample_rate.unwrap_or(default.sample_rate());
    let ranges: Vec<cpal::SupportedStreamConfigRange> = device
        .supported_input_configs()
        .map_err(|e| dev_err(format!("cannot list configurations: {e}")))?
        .collect();
    let fits = |r: &cpal::SupportedStreamConfigRange| {
        req.channels.is_none_or(|c| r.channels() == c)
            && req.format.is_none_or(|f| r.sample_format() == f)
            && (r.min_sample_rate()..=r.max_sample_rate()).contains(&rate)
    };
    // Prefer the default's format and channel count among the fitting ranges.
    let best = ranges.iter().filter(|r| fits(r)).max_by_key(|r| {
        (r.sample_format() == default.sample_format()) as u8
            + (r.channels() == default.channels()) as u8
    });
    match best {
        Some(r) => Ok((*r).with_sample_rate(rate)),
        None => Err(dev_err(format!(
            "does not support {rate} Hz{}{}; supported: {}",
            req.channels
                .map_or(String::new(), |c| format!(", {c} channels")),
            req.format.map_or(String::new(), |f| format!(", {f:?}")),
            ranges
                .iter()
                .map(|r| format!(
                    "{}-{} Hz {} ch {:?}",
                    r.min_sample_rate(),
                    r.max_sample_rate(),
                    r.channels(),
                    r.sample_format()
                ))
                .collect::<Vec<_>>()
                .join("; ")
        ))),
    }
}

/// Stream health as seen by the error callback.
pub mod health {
    pub const OK: u8 = 0;
    pub const DEVICE_GONE: u8 = 1;
    pub const OTHER_ERROR: u8 = 2;
}

/// The capture block (device period) asked for by default, milliseconds (`audio.block_ms`).
pub const DEFAULT_BLOCK_MS: u32 = 5;

/// An open, playing capture stream and the worker's end of its ring.
pub struct Capture {
    _stream: cpal::Stream,
    pub consumer: CaptureConsumer,
    pub sample_rate: u32,
    pub channels: u16,
    pub device_id: String,
    /// The host the device was opened on.
    pub host: HostKind,
    /// Frames per callback as the backend set it up (None where it cannot tell).
    pub period_frames: Option<u32>,
    health: Arc<AtomicU8>,
    counters: Arc<crate::audio::ring::CaptureCounters>,
}

impl Capture {
    /// Opens `name` (or the default input) on the host "auto" picks ([`AudioHost::Auto`]) at the requested (or
    /// its default) configuration, with a ring of `ring_seconds`, asking for [`DEFAULT_BLOCK_MS`] blocks.
    pub fn open(
        name: Option<&str>,
        req: CaptureRequest,
        ring_seconds: f32,
        clock: MonotonicClock,
    ) -> Result<Capture, AudioError> {
        Self::open_with_blocks(
            AudioHost::Auto,
            name,
            req,
            ring_seconds,
            DEFAULT_BLOCK_MS,
            clock,
        )
    }

    /// [`Capture::open`] on the hosts `host` allows, asking the device for callbacks of `block_ms`
    /// milliseconds (clamped to the range the device reports; devices that report none keep their own period):
    /// the device period is latency too, the newest sample of a frame waits for the end of its block.
    pub fn open_with_blocks(
        host: AudioHost,
        name: Option<&str>,
        req: CaptureRequest,
        ring_seconds: f32,
        block_ms: u32,
        clock: MonotonicClock,
    ) -> Result<Capture, AudioError> {
        let c = Self::open_paused(host, name, req, ring_seconds, block_ms, clock)?;
        c.play()?;
        Ok(c)
    }

    /// [`Capture::open_with_blocks`] without starting the stream: the device is found and configured (its rate
    /// and channels are known) but delivers nothing until [`Capture::play`]. `adamesh live` opens the
    /// microphone this way while the models load, so the first callback comes when the pipeline can take it.
    pub fn open_paused(
        host: AudioHost,
        name: Option<&str>,
        req: CaptureRequest,
        ring_seconds: f32,
        block_ms: u32,
        clock: MonotonicClock,
    ) -> Result<Capture, AudioError> {
        let (device, host) = host::find_device(host, name)?;
        let device_id = device.id().map(|i| i.to_string()).unwrap_or_default();
        let dev_err = |reason: String| AudioError::Device {
            name: device_id.clone(),
            reason,
        };
        let supported = pick_config(&device, req, &dev_err)?;
        let sample_rate = supported.sample_rate();
        super::check_rate(sample_rate)?;
        let channels = supported.channels();
        if channels == 0 {
            return Err(AudioError::Channels { channels });
        }
        let capacity = ((sample_rate as f32 * ring_seconds.max(0.1)) as usize).max(1024);
        let (producer, consumer) = capture_ring(capacity, 1024);
        let counters = consumer.counters().clone();
        let health = Arc::new(AtomicU8::new(health::OK));
        let mut config = supported.config();
        // Ask for `block_ms` callbacks where the device says it can: the device's buffering is latency too.
        if let cpal::SupportedBufferSize::Range { min, max } = *supported.buffer_size() {
            let want = (sample_rate * block_ms.max(1) / 1000).clamp(min.max(1), max.max(1));
            config.buffer_size = cpal::BufferSize::Fixed(want);
        }
        let format = supported.sample_format();
        let stream = match format {
            SampleFormat::I8 => build::<i8>(&device, config, producer, clock, health.clone()),
            SampleFormat::I16 => build::<i16>(&device, config, producer, clock, health.clone()),
            SampleFormat::I24 => {
                build::<cpal::I24>(&device, config, producer, clock, health.clone())
            }
            SampleFormat::I32 => build::<i32>(&device, config, producer, clock, health.clone()),
            SampleFormat::I64 => build::<i64>(&device, config, producer, clock, health.clone()),
            SampleFormat::U8 => build::<u8>(&device, config, producer, clock, health.clone()),
            SampleFormat::U16 => build::<u16>(&device, config, producer, clock, health.clone()),
            SampleFormat::U24 => {
                build::<cpal::U24>(&device, config, producer, clock, health.clone())
            }
            SampleFormat::U32 => build::<u32>(&device, config, producer, clock, health.clone()),
            SampleFormat::U64 => build::<u64>(&device, config, producer, clock, health.clone()),
            SampleFormat::F32 => build::<f32>(&device, config, producer, clock, health.clone()),
            SampleFormat::F64 => build::<f64>(&device, config, producer, clock, health.clone()),
            other => return Err(dev_err(format!("unsupported sample format {other:?}"))),
        }
        .map_err(|e| dev_err(format!("cannot open input stream: {e}")))?;
        let period_frames = stream.buffer_size().ok();
        Ok(Capture {
            host,
            period_frames,
            _stream: stream,
            consumer,
            sample_rate,
            channels,
            device_id,
            health,
            counters,
        })
    }

    /// Starts (or resumes) the stream.
    pub fn play(&self) -> Result<(), AudioError> {
        self._stream.play().map_err(|e| AudioError::Device {
            name: self.device_id.clone(),
            reason: format!("cannot start input stream: {e}"),
        })
    }

    /// Callbacks delivered so far.
    pub fn callbacks(&self) -> u64 {
        self.counters.callbacks.load(Ordering::Relaxed)
    }

    /// OK, DEVICE_GONE or OTHER_ERROR (see [`health`]).
    pub fn health(&self) -> u8 {
        self.health.load(Ordering::Relaxed)
    }
}

fn build<T>(
    device: &cpal::Device,
    config: cpal::StreamConfig,
    mut producer: CaptureProducer,
    clock: MonotonicClock,
    health_flag: Arc<AtomicU8>,
) -> Result<cpal::Stream, cpal::Error>
where
    T: SizedSample + Send + 'static,
    f32: FromSample<T>,
{
    let channels = config.channels as usize;
    let counters = producer.counters().clone();
    device.build_input_stream::<T, _, _>(
        config,
        move |data: &[T], _info: &cpal::InputCallbackInfo| {
            // Real-time: a clock read, conversion, and lock-free pushes. Nothing else.
            let now = clock.now();
            producer.push_interleaved(data, channels, now, |s| {
                <f32 as FromSample<T>>::from_sample_(s)
            });
        },
        move |err: cpal::Error| {
            // Not the data callback, but kept as light: classify and store.
            if matches!(err.kind(), cpal::ErrorKind::Xrun) {
                counters.xruns.fetch_add(1, Ordering::Relaxed);
            }
            let code = match err.kind() {
                cpal::ErrorKind::DeviceNotAvailable
                | cpal::ErrorKind::HostUnavailable
                | cpal::ErrorKind::StreamInvalidated
                | cpal::ErrorKind::BackendError
                | cpal::ErrorKind::Other => health::DEVICE_GONE,
                // Xruns, route changes, refused RT promotion: the stream goes on.
                _ => health::OTHER_ERROR,
            };
            if code == health::DEVICE_GONE || health_flag.load(Ordering::Relaxed) == health::OK {
                health_flag.store(code, Ordering::Relaxed);
            }
        },
        Some(Duration::from_secs(3)),
    )
}

/// How long to wait between attempts to reopen a vanished device.
pub const REOPEN_INTERVAL: Duration = Duration::from_millis(500);
