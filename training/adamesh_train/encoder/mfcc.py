"""MFCC k-means units: the targets of HuBERT's first-iteration masked prediction.

MFCC definition (numpy, float64, every parameter is also stored in the units file, row K + 2):
    audio x: mono float at 16 kHz (int16 / 32768), the CLEAN corpus audio (before augmentation).
    pre-emphasis: y[n] = x[n] - 0.97 x[n - 1] (y[0] = x[0]).
    frame j (j = 0 .. J-1, J = floor((S - 400) / 160) + 1 if S >= 400 else 0) covers samples [160 j, 160 j + 400):
        25 ms window, 10 ms hop, no centering, no padding; its centre is sample 160 j + 200. The encoder's 50 Hz
        frame t (samples [320 t, 320 t + 400), centre 320 t + 200) is exactly MFCC frame 2 t.
    window: Hamming of length 400; FFT 512 (zero padded), power |X|^2.
    mel: 40 triangular HTK filters between 20 and 7600 Hz (pose/mel.py's construction), ln(max(., 1e-10)).
    cepstra: DCT-II (orthonormal) of the 40 log energies, coefficients 0..12 (13, c0 included).
    deltas: d[j] = sum_{n=1..2} n (c[j+n] - c[j-n]) / (2 sum n^2) with edge frames repeated; delta-deltas the
        same on d. Feature = [c, d, dd], 39 dims.
Units: the 39-d features are standardized with the fitted mean/std (per dim), then assigned to the nearest of K
centroids (squared L2).

Units file (`.npy`, float32, shape [K + 3, 39], allow_pickle=False):
    rows 0..K-1: centroids (standardized space); row K: mean; row K+1: std;
    row K+2: parameters [format 1, sample_rate, win, hop, n_fft, n_mels, n_ceps, delta_n, fmin, fmax,
                        preemph, log_floor, K, frames fitted on, mean squared distance, 0 ...].
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .kmeans import kmeans
from .model import HOP, RECEPTIVE_FIELD

SAMPLE_RATE = 16000
WIN = 400
MFCC_HOP = 160
N_FFT = 512
N_MELS = 40
N_CEPS = 13
DELTA_N = 2
FMIN, FMAX = 20.0, 7600.0
PREEMPH = 0.97
LOG_FLOOR = 1e-10
DIM = 3 * N_CEPS
FORMAT = 1
IGNORE = -100  # target of frames without a unit (past the end of the audio)


def n_mfcc_frames(n_samples: int) -> int:
    return 0 if n_samples < WIN else (n_samples - WIN) // MFCC_HOP + 1


def _mel_filterbank() -> np.ndarray:
    hz2mel = lambda f: 2595.0 * np.log10(1.0 + np.asarray(f, np.float64) / 700.0)
    h = 700.0 * (10.0 ** (np.linspace(hz2mel(FMIN), hz2mel(FMAX), N_MELS + 2) / 2595.0) - 1.0)
    f = np.arange(N_FFT // 2 + 1, dtype=np.float64) * SAMPLE_RATE / N_FFT
    lo, c, hi = h[:-2, None], h[1:-1, None], h[2:, None]
    return np.maximum(0.0, np.minimum((f - lo) / (c - lo), (hi - f) / (hi - c)))


def _dct_matrix() -> np.ndarray:
    n = np.arange(N_MELS)
    k = np.arange(N_CEPS)[:, None]
    m = np.cos(np.pi / N_MELS * (n + 0.5) * k) * np.sqrt(2.0 / N_MELS)
    m[0] /= np.sqrt(2.0)
    return m  # [N_CEPS, N_MELS]


_FB = _mel_filterbank()
_DCT = _dct_matrix()
_WINDOW = np.hamming(WIN)


def deltas(c: np.ndarray, n: int = DELTA_N) -> np.ndarray:
    if len(c) == 0:
        return c.copy()
    p = np.pad(c, ((n, n), (0, 0)), mode="edge")
    den = 2 * sum(i * i for i in range(1, n + 1))
    t = len(c)
    return sum(i * (p[n + i:n + i + t] - p[n - i:n - i + t]) for i in range(1, n + 1)) / den


def mfcc(audio: np.ndarray) -> np.ndarray:
    """[S] float audio -> [J, 39] float32 (13 MFCC + deltas + delta-deltas) at 100 Hz (module docstring)."""
    x = np.asarray(audio, np.float64).reshape(-1)
    j = n_mfcc_frames(len(x))
    if j == 0:
        return np.zeros((0, DIM), np.float32)
    y = np.concatenate([x[:1], x[1:] - PREEMPH * x[:-1]])
    idx = np.arange(j)[:, None] * MFCC_HOP + np.arange(WIN)[None]
    spec = np.fft.rfft(y[idx] * _WINDOW, N_FFT)
    p = spec.real ** 2 + spec.imag ** 2
    c = np.log(np.maximum(p @ _FB.T, LOG_FLOOR)) @ _DCT.T
    d = deltas(c)
    return np.concatenate([c, d, deltas(d)], 1).astype(np.float32)


def mfcc_frame_of(positions: np.ndarray) -> np.ndarray:
    """The MFCC frame whose centre (160 j + 200) is nearest to each (fractional) sample position."""
    return np.round((np.asarray(positions, np.float64) - WIN // 2) / MFCC_HOP).astype(np.int64)


def encoder_frame_positions(n_frames: int) -> np.ndarray:
    """Centres of the encoder's 50 Hz frames (samples): 320 t + 200."""
    return np.arange(n_frames) * HOP + RECEPTIVE_FIELD // 2


@dataclass
class Units:
    centroids: np.ndarray  # [K, 39] f32, standardized space
    mean: np.ndarray       # [39]
    std: np.ndarray        # [39]
    frames: int = 0
    mean_sq_dist: float = 0.0

    @property
    def k(self) -> int:
        return len(self.centroids)

    def assign_features(self, f: np.ndarray) -> np.ndarray:
        z = (np.asarray(f, np.float32) - self.mean) / self.std
        c = self.centroids
        d = (z ** 2).sum(1, keepdims=True) - 2 * z @ c.T + (c ** 2).sum(1)[None]
        return d.argmin(1).astype(np.int16)

    def assign(self, audio: np.ndarray) -> np.ndarray:
        """Unit of every 100 Hz MFCC frame of `audio`: [J] int16."""
        return self.assign_features(mfcc(audio))

    def params_row(self) -> np.ndarray:
        p = [FORMAT, SAMPLE_RATE, WIN, MFCC_HOP, N_FFT, N_MELS, N_CEPS, DELTA_N, FMIN, FMAX, PREEMPH, LOG_FLOOR,
             self.k, self.frames, self.mean_sq_dist]
        row = np.zeros(DIM, np.float32)
        row[:len(p)] = p
        return row

    def save(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arr = np.concatenate([self.centroids, self.mean[None], self.std[None], self.params_row()[None]]
                             ).astype("<f4")
        with open(path, "wb") as fh:
            np.save(fh, np.ascontiguousarray(arr), allow_pickle=False)
        return path

    @classmethod
    def load(cls, path: Path) -> "Units":
        a = np.load(path, allow_pickle=False)
        p = a[-1]
        want = [FORMAT, SAMPLE_RATE, WIN, MFCC_HOP, N_FFT, N_MELS, N_CEPS, DELTA_N, FMIN, FMAX]
        if a.ndim != 2 or a.shape[1] != DIM or not np.allclose(p[:len(want)], want):
            raise ValueError(f"{path}: not an MFCC units file of this definition (params {p[:12].tolist()})")
        k = int(p[12])
        if a.shape[0] != k + 3:
            raise ValueError(f"{path}: {a.shape[0]} rows, expected K + 3 = {k + 3}")
        return cls(a[:k].copy(), a[k].copy(), a[k + 1].copy(), int(p[13]), float(p[14]))


def fit_units(feats: np.ndarray, k: int = 100, seed: int = 0, iters: int = 30) -> Units:
    """Standardize, then k-means (k-means++ seeding, Lloyd; the encoder export's implementation)."""
    feats = np.asarray(feats, np.float32)
    mean = feats.mean(0)
    std = feats.std(0) + 1e-6
    c, inertia = kmeans((feats - mean) / std, k, iters=iters, seed=seed)
    return Units(c, mean.astype(np.float32), std.astype(np.float32), len(feats), inertia)
