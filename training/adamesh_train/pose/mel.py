"""Log-mel spectrogram, the Pose GPT's prosody input. Exact and simple so the Rust runtime can reproduce it.

Definition (every parameter is also written into pose_gpt_step.onnx metadata as mel_*):
    audio x: mono float in [-1, 1] at 16 kHz (as read from a 16-bit WAV: int16 / 32768).
    frame t (t = 0 .. T-1, T = floor((S - 400) / 320) + 1 if S >= 400 else 0) covers samples [320 t, 320 t + 400):
        no centering, no padding; the same frames as the speech encoder's 50 Hz features.
    window: periodic Hann of length 400, w[n] = 0.5 - 0.5 cos(2 pi n / 400), n = 0..399.
    FFT: the 400 windowed samples followed by 112 zeros (n_fft 512), real DFT, bins k = 0..256 at f_k = k 16000 / 512.
    power: P[k] = re^2 + im^2 (no scaling by 1/n_fft).
    mel scale (HTK): m(f) = 2595 log10(1 + f / 700), f(m) = 700 (10^(m / 2595) - 1).
    filters: n_mels + 2 points equally spaced in m from m(0) to m(8000), converted to Hz: h_0 .. h_{n_mels+1};
        filter j (j = 0 .. n_mels-1) has weight at bin k
            W[j, k] = max(0, min((f_k - h_j) / (h_{j+1} - h_j), (h_{j+2} - f_k) / (h_{j+2} - h_{j+1})))
        computed on the exact bin frequencies (no rounding of the edges to bins), no area normalization.
    mel[t, j] = ln(max(sum_k W[j, k] P_t[k], 1e-10)).
Computed in float64, returned as float32. Reference implementation: log_mel below (numpy, no other dependency).
"""
from __future__ import annotations

import numpy as np

SAMPLE_RATE = 16000
HOP = 320
WIN = 400
N_FFT = 512
N_MELS = 40
FMIN = 0.0
FMAX = 8000.0
LOG_FLOOR = 1e-10


def mel_params(n_mels: int = N_MELS) -> dict:
    return {"mel_sample_rate": SAMPLE_RATE, "mel_n_fft": N_FFT, "mel_win": WIN, "mel_hop": HOP, "mel_bins": n_mels,
            "mel_fmin": FMIN, "mel_fmax": FMAX, "mel_log_floor": LOG_FLOOR, "mel_window": "hann_periodic",
            "mel_scale": "htk", "mel_norm": "none", "mel_log": "ln", "mel_power": 2, "mel_center": "false"}


def hz_to_mel(f):
    return 2595.0 * np.log10(1.0 + np.asarray(f, np.float64) / 700.0)


def mel_to_hz(m):
    return 700.0 * (10.0 ** (np.asarray(m, np.float64) / 2595.0) - 1.0)


def mel_filterbank(n_mels: int = N_MELS) -> np.ndarray:
    """[n_mels, N_FFT // 2 + 1] float64 triangular filters (see the module docstring)."""
    h = mel_to_hz(np.linspace(hz_to_mel(FMIN), hz_to_mel(FMAX), n_mels + 2))
    f = np.arange(N_FFT // 2 + 1, dtype=np.float64) * SAMPLE_RATE / N_FFT
    lo, c, hi = h[:-2, None], h[1:-1, None], h[2:, None]
    return np.maximum(0.0, np.minimum((f - lo) / (c - lo), (hi - f) / (hi - c)))


def n_frames(n_samples: int) -> int:
    return 0 if n_samples < WIN else (n_samples - WIN) // HOP + 1


def log_mel(audio: np.ndarray, n_mels: int = N_MELS) -> np.ndarray:
    """[S] float audio -> [T, n_mels] float32."""
    x = np.asarray(audio, np.float64).reshape(-1)
    t = n_frames(x.shape[0])
    if t == 0:
        return np.zeros((0, n_mels), np.float32)
    idx = np.arange(t)[:, None] * HOP + np.arange(WIN)[None]
    win = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(WIN) / WIN)
    spec = np.fft.rfft(x[idx] * win, n=N_FFT, axis=1)
    power = spec.real ** 2 + spec.imag ** 2
    m = power @ mel_filterbank(n_mels).T
    return np.log(np.maximum(m, LOG_FLOOR)).astype(np.float32)
