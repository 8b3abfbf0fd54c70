"""Audio helpers: WAV I/O, resampling to 16 kHz, level normalization, and the frame features (loudness, F0) that
the procedural face tracks are driven by."""
from __future__ import annotations

import io
import wave
from math import gcd

import numpy as np
from scipy.signal import resample_poly

from ..arkit import FPS, SAMPLE_RATE

HOP = SAMPLE_RATE // FPS  # 640 samples per 40 ms frame


def read_wav(path) -> tuple[np.ndarray, int]:
    """Mono float32 in [-1, 1] and the sample rate."""
    with wave.open(str(path), "rb") as w:
        sr, ch, width, n = w.getframerate(), w.getnchannels(), w.getsampwidth(), w.getnframes()
        raw = w.readframes(n)
    if width != 2:
        raise ValueError(f"{path}: only 16-bit PCM is supported, got {8 * width}-bit")
    x = np.frombuffer(raw, dtype="<i2").astype(np.float32) / 32768.0
    if ch > 1:
        x = x.reshape(-1, ch).mean(axis=1)
    return x, sr


def wav_bytes(x: np.ndarray, sr: int = SAMPLE_RATE) -> bytes:
    """16-bit PCM mono WAV; deterministic bytes."""
    pcm = np.clip(np.round(x * 32767.0), -32768, 32767).astype("<i2")
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(sr)
        w.writeframes(pcm.tobytes())
    return buf.getvalue()


def resample(x: np.ndarray, sr: int, target: int = SAMPLE_RATE) -> np.ndarray:
    if sr == target:
        return x.astype(np.float32)
    g = gcd(sr, target)
    return resample_poly(x.astype(np.float64), target // g, sr // g).astype(np.float32)


def to_target_samples(pos: int, sr: int, target: int = SAMPLE_RATE) -> int:
    return int(round(pos * target / sr))


def normalize_level(x: np.ndarray, rms_db: float, rng: np.random.Generator) -> np.ndarray:
    """Scales speech to rms_db dBFS (RMS over its loud half), soft-limits peaks and adds -75 dBFS dither."""
    frames = x[: len(x) // 160 * 160].reshape(-1, 160)
    e = np.sqrt((frames.astype(np.float64) ** 2).mean(axis=1) + 1e-12)
    if e.size == 0 or e.max() < 1e-6:
        raise ValueError("silent audio")
    ref = np.sqrt(np.mean(np.sort(e)[len(e) // 2:] ** 2))
    y = x * (10 ** (rms_db / 20) / ref)
    y = np.tanh(y / 0.95) * 0.95  # soft limiter, transparent below about -6 dBFS
    y = y + rng.normal(0.0, 10 ** (-75 / 20), size=y.shape)
    return y.astype(np.float32)


def frame_count(n_samples: int) -> int:
    """Frames at 25 fps: frame i covers samples [640 i, 640 (i+1)); the last one may be partial."""
    return -(-n_samples // HOP)


def loudness_db(x: np.ndarray, n_frames: int) -> np.ndarray:
    """RMS level in dBFS per 25 fps frame (80 ms Hann window centred on the frame)."""
    win = 2 * HOP
    pad = np.pad(x.astype(np.float64), (win // 2, win + n_frames * HOP - len(x)))
    idx = (np.arange(n_frames) * HOP + HOP // 2)[:, None] + np.arange(win)[None, :]
    w = np.hanning(win)
    seg = pad[idx] * w
    rms = np.sqrt((seg ** 2).sum(axis=1) / (w ** 2).sum() + 1e-12)
    return (20 * np.log10(rms + 1e-9)).astype(np.float32)


def f0_track(x: np.ndarray, n_frames: int, fmin: float = 60.0, fmax: float = 420.0) -> np.ndarray:
    """F0 in Hz per 25 fps frame (0 where unvoiced): normalized autocorrelation on 40 ms windows every 10 ms,
    median of the voiced 10 ms estimates inside each frame."""
    sr, hop, win = SAMPLE_RATE, SAMPLE_RATE // 100, SAMPLE_RATE // 25
    n10 = n_frames * 4
    pad = np.pad(x.astype(np.float64), (win // 2, win + n10 * hop - len(x)))
    idx = (np.arange(n10) * hop + hop // 2)[:, None] + np.arange(win)[None, :]
    seg = pad[idx]
    seg = seg - seg.mean(axis=1, keepdims=True)
    energy = (seg ** 2).sum(axis=1)
    nfft = 2048
    spec = np.fft.rfft(seg * np.hanning(win), nfft)
    ac = np.fft.irfft(np.abs(spec) ** 2, nfft)[:, : win]
    lag_w = np.fft.irfft(np.abs(np.fft.rfft(np.hanning(win), nfft)) ** 2, nfft)[:win]
    ac = ac / np.maximum(lag_w[None, :], 1e-9)
    ac = ac / np.maximum(ac[:, :1], 1e-12)
    lo, hi = int(sr / fmax), int(sr / fmin)
    lag = lo + np.argmax(ac[:, lo:hi], axis=1)
    peak = ac[np.arange(n10), lag]
    loud = energy > (energy.max() * 10 ** (-40 / 10))
    voiced = (peak > 0.45) & loud
    f0 = np.where(voiced, sr / lag, 0.0).reshape(n_frames, 4)
    out = np.zeros(n_frames, dtype=np.float32)
    for i in range(n_frames):
        v = f0[i][f0[i] > 0]
        if len(v) >= 2:
            out[i] = np.median(v)
    return out
