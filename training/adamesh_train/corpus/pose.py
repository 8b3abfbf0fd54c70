"""Procedural head pose (pitch, yaw, roll in degrees, 25 fps) from speech activity, loudness, pitch accents,
semantic cues and a persona's pose style.

Conventions: pitch > 0 = chin down (a nod starts positive), yaw > 0 = face turns to the persona's left,
roll > 0 = head tilts towards the persona's left shoulder.

Components (100 Hz, summed, smoothed by a critically damped second-order filter, then averaged to 25 fps):
- tilt bias: the persona's static pitch/yaw/roll offsets;
- idle sway: low-pass noise (about 0.25 Hz x tempo), present in pauses too;
- speech motion: band-passed noise (0.5-1.5 Hz x tempo) gated by a speech/loudness envelope;
- accent beats: a short downward pitch pulse at each pitch accent (plus a small yaw turn);
- nods: a damped pitch oscillation (about 2.2 Hz x tempo) starting at each affirmation word;
- shakes: a damped yaw oscillation (about 2.6 Hz x tempo) at each negation word;
- question tilt: a roll tilt (and a slight chin-up) easing in over the last words of a question.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import butter, lfilter, sosfiltfilt

from .expression import RATE, SUB, speech_mask
from .personas import PoseStyle
from .phones import Segment
from .prosody import Accent, Cue

LIMITS = np.array([30.0, 45.0, 25.0])


@dataclass(frozen=True)
class PoseEvent:
    kind: str  # "nod" | "shake" | "tilt" | "beat"
    start: float
    end: float
    amplitude: float  # degrees


def _band_noise(rng, n: int, lo: float, hi: float) -> np.ndarray:
    pad = 4 * RATE
    x = rng.normal(0, 1, n + 2 * pad)
    if lo <= 0:
        sos = butter(2, min(hi, 0.45 * RATE) / (RATE / 2), btype="low", output="sos")
    else:
        sos = butter(2, [lo / (RATE / 2), min(hi, 0.45 * RATE) / (RATE / 2)], btype="band", output="sos")
    y = sosfiltfilt(sos, x)[pad:pad + n]
    return y / (y.std() + 1e-9)


def _damped(t: np.ndarray, t0: float, freq: float, decay: float, length: float) -> np.ndarray:
    u = t - t0
    m = (u >= 0) & (u <= length)
    y = np.zeros_like(t)
    # sin^2 onset keeps the start smooth; the oscillation starts in the positive direction
    ramp = np.clip(u[m] / 0.08, 0, 1)
    y[m] = np.sin(2 * np.pi * freq * u[m]) * np.exp(-u[m] / decay) * ramp * np.clip((length - u[m]) / 0.1, 0, 1)
    return y


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return x * x * (3 - 2 * x)


def _critically_damped(x: np.ndarray, tau: float) -> np.ndarray:
    """Two cascaded one-pole low-passes run forwards and backwards (zero phase)."""
    a = np.exp(-1.0 / (tau * RATE))

    def one_pole(v):
        y, _ = lfilter([1 - a], [1, -a], v, zi=[a * v[0]])
        return y
    y = one_pole(one_pole(x))
    return one_pole(one_pole(y[::-1]))[::-1]


def pose_track(phones: list[Segment], n_frames: int, loud_db: np.ndarray, accents: list[Accent], cues: list[Cue],
               style: PoseStyle, rng: np.random.Generator) -> tuple[np.ndarray, list[PoseEvent]]:
    """[n_frames, 3] float32 degrees and the scripted events (for plots and analysis)."""
    n = n_frames * SUB
    t = (np.arange(n) + 0.5) / RATE
    tempo = float(np.clip(style.tempo, 0.3, 3.0))
    amp = style.amplitude
    axis = np.array([1.0, 1.3, 0.6])
    pose = np.zeros((n, 3))
    events: list[PoseEvent] = []

    # idle sway
    for k in range(3):
        pose[:, k] += amp * style.idle_sway * axis[k] * 1.6 * _band_noise(rng, n, 0.0, 0.25 * tempo)

    # speech-coupled motion
    loud = np.repeat(loud_db, SUB)[:n]
    ref = float(np.percentile(loud_db, 90))
    env = speech_mask(phones, t) * np.clip((loud - ref + 25.0) / 25.0, 0, 1.2)
    env = gaussian_filter1d(env, 0.25 * RATE)
    for k in range(3):
        pose[:, k] += amp * style.speech_motion * axis[k] * 1.4 * env * _band_noise(rng, n, 0.5 * tempo,
                                                                                      1.5 * tempo)

    # beats on pitch accents
    for a in accents:
        width = 0.12 / tempo
        size = amp * style.accent_gain * 2.5 * a.strength
        pose[:, 0] += size * np.exp(-0.5 * ((t - a.time - 0.04) / width) ** 2)
        pose[:, 1] += 0.3 * size * rng.choice([-1.0, 1.0]) * np.exp(-0.5 * ((t - a.time) / (1.5 * width)) ** 2)
        if size > 0:
            events.append(PoseEvent("beat", a.time - 2 * width, a.time + 2 * width, size))

    last_nod = last_shake = -10.0
    for c in cues:
        if c.kind == "affirm" and c.start - last_nod > 0.5:
            size = amp * style.nod_gain * 4.0 * rng.uniform(0.8, 1.2)
            length = 1.1 / tempo
            pose[:, 0] += size * _damped(t, c.start, 2.2 * tempo, 0.45 / tempo, length)
            last_nod = c.start
            if size > 0:
                events.append(PoseEvent("nod", c.start, c.start + length, size))
        elif c.kind == "negate" and c.start - last_shake > 0.5:
            size = amp * style.shake_gain * 5.0 * rng.uniform(0.8, 1.2)
            length = 1.2 / tempo
            pose[:, 1] += size * rng.choice([-1.0, 1.0]) * _damped(t, c.start, 2.6 * tempo, 0.5 / tempo, length)
            last_shake = c.start
            if size > 0:
                events.append(PoseEvent("shake", c.start, c.start + length, size))
        elif c.kind == "question":
            size = amp * style.question_tilt * 6.0
            ramp_in = _smoothstep((t - c.start) / max(c.end - c.start, 0.2))
            ramp_out = 1.0 - _smoothstep((t - c.end - 0.4) / 0.6)
            shape = ramp_in * ramp_out
            pose[:, 2] += style.tilt_side * size * shape
            pose[:, 0] -= 0.3 * size * shape
            if size > 0:
                events.append(PoseEvent("tilt", c.start, c.end + 1.0, size))

    pose = np.stack([_critically_damped(pose[:, k], 0.025) for k in range(3)], axis=1)
    pose += np.array([style.pitch_bias, style.yaw_bias, style.roll_bias])[None, :]
    pose = LIMITS * np.tanh(pose / LIMITS)  # soft limits
    out = pose.reshape(n_frames, SUB, 3).mean(axis=1)
    return out.astype(np.float32), events
