"""Procedural ARKit-52 expression tracks at 25 fps from phone timings, loudness, pitch accents and a persona.

Layers, in order (computed on a 100 Hz grid, then averaged to 25 fps):
1. visemes: a target per phone (diphthongs glide between two), blended across neighbours with a dominance
   model (Cohen-Massaro style): each phone's influence is flat over its core and decays exponentially outside,
   slower before its onset (anticipation; lip rounding anticipates most) than after it (carry-over). Every
   phone class has its own dominance on jaw, lips and tongue, so lips follow the vowels through /t d n k/.
2. jaw: vowel openness from the targets, scaled by loudness (relative to the utterance) and the identity's
   jaw range.
3. persona style: articulation gain, speed (sharpness of the dominance functions and of the final smoothing),
   emotion offsets with slowly varying intensity, smile bias, left/right asymmetry.
4. prosody: brow raise (or lowering for angry/disgusted) and cheek squint on pitch accents.
5. identity: a static rest face from the persona's identity vector.
6. eyes: blinks (Poisson, more at pause onsets) and gaze shifts.
7. closure: lips are sealed (mouthClose = jawOpen, no funnel or lip raise) on every frame inside a p/b/m, or on
   the frame nearest a p/b/m too short to contain a frame centre.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..arkit import ARKIT_NAMES, FPS, INDEX, SAMPLE_RATE
from .personas import ExpressionStyle
from .phones import BILABIALS, SIL, Segment
from .prosody import Accent

SUB = 4  # 100 Hz internal grid
RATE = FPS * SUB
N = len(ARKIT_NAMES)
_PAIRED = ("mouthStretch", "mouthSmile", "mouthUpperUp", "mouthLowerDown", "mouthPress", "mouthFrown",
           "mouthDimple", "browDown", "browOuterUp", "cheekSquint", "noseSneer", "eyeSquint", "eyeWide",
           "eyeBlink", "eyeLookDown", "eyeLookUp")


def _vec(**kw) -> np.ndarray:
    v = np.zeros(N, dtype=np.float64)
    for k, val in kw.items():
        if k in INDEX:
            v[INDEX[k]] += val
        elif k in _PAIRED:
            v[INDEX[k + "Left"]] += val
            v[INDEX[k + "Right"]] += val
        else:
            raise KeyError(k)
    return v


VOWEL_TARGETS = {
    "AA": _vec(jawOpen=.62, mouthLowerDown=.22, mouthStretch=.06),
    "AE": _vec(jawOpen=.50, mouthStretch=.30, mouthUpperUp=.12, mouthLowerDown=.18),
    "AH": _vec(jawOpen=.40, mouthLowerDown=.12),
    "AO": _vec(jawOpen=.50, mouthFunnel=.35, mouthPucker=.10),
    "EH": _vec(jawOpen=.36, mouthStretch=.22, mouthLowerDown=.10),
    "ER": _vec(jawOpen=.22, mouthFunnel=.28, mouthPucker=.18),
    "IH": _vec(jawOpen=.24, mouthStretch=.30),
    "IY": _vec(jawOpen=.14, mouthStretch=.45, mouthSmile=.08),
    "UH": _vec(jawOpen=.22, mouthFunnel=.25, mouthPucker=.25),
    "UW": _vec(jawOpen=.14, mouthPucker=.65, mouthFunnel=.30),
}
DIPHTHONGS = {"AW": ("AA", "UW"), "AY": ("AA", "IY"), "EY": ("EH", "IY"), "OW": ("AO", "UW"),
              "OY": ("AO", "IY")}
_SH = _vec(jawOpen=.12, mouthFunnel=.50, mouthPucker=.28, mouthUpperUp=.12)
CONSONANT_TARGETS = {
    "P": _vec(jawOpen=.05, mouthPress=.45, mouthRollLower=.12, mouthRollUpper=.08),
    "B": _vec(jawOpen=.06, mouthPress=.30, mouthRollLower=.10, mouthRollUpper=.06),
    "M": _vec(jawOpen=.06, mouthPress=.20, mouthRollLower=.08),
    "F": _vec(jawOpen=.10, mouthRollLower=.55, mouthUpperUp=.22),
    "V": _vec(jawOpen=.11, mouthRollLower=.50, mouthUpperUp=.20),
    "TH": _vec(jawOpen=.15, tongueOut=.35), "DH": _vec(jawOpen=.14, tongueOut=.25),
    "S": _vec(jawOpen=.07, mouthStretch=.30), "Z": _vec(jawOpen=.07, mouthStretch=.28),
    "SH": _SH, "ZH": _SH, "CH": _SH + _vec(jawOpen=.02), "JH": _SH + _vec(jawOpen=.02),
    "T": _vec(jawOpen=.16), "D": _vec(jawOpen=.16), "N": _vec(jawOpen=.16), "L": _vec(jawOpen=.22),
    "K": _vec(jawOpen=.22), "G": _vec(jawOpen=.22), "NG": _vec(jawOpen=.20),
    "R": _vec(jawOpen=.16, mouthPucker=.35, mouthFunnel=.30), "W": _vec(jawOpen=.08, mouthPucker=.75,
                                                                          mouthFunnel=.40),
    "Y": _vec(jawOpen=.12, mouthStretch=.30), "HH": _vec(jawOpen=.28), SIL: _vec(),
}
# dominance on (jaw, lips, tongue)
_DOM = {"vowel": (.7, .6, .3), "bilabial": (.9, 1.0, .3), "labiodental": (.6, .95, .3), "dental": (.5, .3, 1.0),
        "sibilant": (.6, .5, .5), "postalveolar": (.55, .8, .4), "alveolar": (.4, .15, .8), "velar": (.3, .1, .4),
        "R": (.35, .6, .4), "W": (.4, .95, .3), "Y": (.4, .4, .4), "HH": (.1, .05, .1), SIL: (.5, .4, .5)}
_CLASS = {"P": "bilabial", "B": "bilabial", "M": "bilabial", "F": "labiodental", "V": "labiodental",
          "TH": "dental", "DH": "dental", "S": "sibilant", "Z": "sibilant", "SH": "postalveolar",
          "ZH": "postalveolar", "CH": "postalveolar", "JH": "postalveolar", "T": "alveolar", "D": "alveolar",
          "N": "alveolar", "L": "alveolar", "K": "velar", "G": "velar", "NG": "velar", "R": "R", "W": "W",
          "Y": "Y", "HH": "HH", SIL: SIL}
_JAW = [INDEX["jawOpen"], INDEX["jawForward"]]
_TONGUE = [INDEX["tongueOut"]]
_LIPS = [i for i, n in enumerate(ARKIT_NAMES) if n.startswith("mouth")]
_ROUND = [INDEX["mouthFunnel"], INDEX["mouthPucker"]]
VISEME_CHANNELS = sorted(_JAW + _TONGUE + _LIPS)

EMOTION_OFFSETS = {
    "neutral": _vec(),
    "happy": _vec(mouthSmile=.55, cheekSquint=.40, eyeSquint=.25, mouthDimple=.15, browInnerUp=.05),
    "sad": _vec(mouthFrown=.45, browInnerUp=.50, mouthShrugLower=.25, eyeLookDown=.12, eyeSquint=.10,
                mouthPress=.10),
    "angry": _vec(browDown=.60, noseSneer=.30, eyeSquint=.30, mouthPress=.25, jawForward=.10, mouthFrown=.15),
    "surprised": _vec(browInnerUp=.60, browOuterUp=.60, eyeWide=.55, jawOpen=.12, mouthFunnel=.05),
    "disgusted": _vec(noseSneer=.55, mouthUpperUp=.40, browDown=.30, mouthFrown=.20, cheekSquint=.20,
                      mouthShrugUpper=.20),
    "fearful": _vec(browInnerUp=.55, browOuterUp=.20, eyeWide=.50, mouthStretch=.35, mouthFrown=.10,
                    jawOpen=.05),
    "contempt": _vec(mouthSmileLeft=.35, mouthDimpleLeft=.30, browDownRight=.15, eyeSquintLeft=.10,
                     mouthPressRight=.10),
}
_BROWS_DOWN_EMOTIONS = ("angry", "disgusted")


def identity_offsets(identity) -> np.ndarray:
    """The persona's static rest face (52 offsets) from its identity vector (see personas.IDENTITY_TRAITS)."""
    z = np.asarray(identity, dtype=np.float64)
    p, m = np.maximum(z, 0), np.maximum(-z, 0)
    return (_vec(mouthSmile=.06 * p[0], mouthFrown=.06 * m[0])
            + _vec(jawOpen=.025 * p[1], mouthClose=.025 * p[1], mouthRollLower=.04 * m[1])
            + _vec(browInnerUp=.05 * p[2], browOuterUp=.07 * p[2], browDown=.07 * m[2])
            + _vec(eyeWide=.08 * p[3], eyeSquint=.06 * m[3], eyeBlink=.05 * m[3])
            + _vec(mouthPucker=.05 * p[4], mouthFunnel=.02 * p[4], mouthRollUpper=.05 * m[4])
            + _vec(mouthStretch=.06 * p[5], mouthDimple=.05 * m[5])
            + _vec(jawLeft=.05 * p[6], jawRight=.05 * m[6]))


def jaw_range(identity) -> float:
    return float(np.exp(0.18 * np.asarray(identity)[7]))


def _targets(phones: list[Segment]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per sub-segment: centre, half-width of the flat core (s), target [K, 52], dominance [K, 52]."""
    centres, halves, targets, doms = [], [], [], []
    for p in phones:
        s, e = p.start / SAMPLE_RATE, p.end / SAMPLE_RATE
        if p.label in DIPHTHONGS:
            a, b = DIPHTHONGS[p.label]
            m = s + 0.5 * (e - s)
            pieces = [(VOWEL_TARGETS[a], s, m, "vowel"), (VOWEL_TARGETS[b], m, e, "vowel")]
        elif p.label in VOWEL_TARGETS:
            pieces = [(VOWEL_TARGETS[p.label], s, e, "vowel")]
        else:
            pieces = [(CONSONANT_TARGETS[p.label], s, e, _CLASS[p.label])]
        for tgt, a, b, cls in pieces:
            jaw, lips, tongue = _DOM[cls]
            d = np.full(N, lips)
            d[_JAW] = jaw
            d[_TONGUE] = tongue
            centres.append(0.5 * (a + b))
            halves.append(0.3 * (b - a) if cls != SIL else 0.5 * (b - a) - 0.04)
            targets.append(tgt)
            doms.append(d)
    return (np.array(centres), np.maximum(np.array(halves), 0.0), np.array(targets), np.array(doms))


def coarticulate(phones: list[Segment], t: np.ndarray, speed: float) -> np.ndarray:
    """Blended viseme channels [len(t), 52] (non-viseme channels are 0). A phone's influence is counted within
    1.5 s of its centre (beyond that it has decayed below 3e-5)."""
    c, h, tgt, dom = _targets(phones)
    num = np.zeros((len(t), N))
    den = np.full((len(t), N), 1e-9)
    rest = [i for i in VISEME_CHANNELS if i not in _ROUND]
    groups = ((np.array(_ROUND), 7.0, 16.0), (np.array(rest), 12.0, 18.0))
    dt = t[1] - t[0] if len(t) > 1 else 1.0
    reach = int(np.ceil(1.5 / dt))
    for k in range(len(c)):
        i0 = max(0, int(np.searchsorted(t, c[k] - h[k])) - reach)
        i1 = min(len(t), int(np.searchsorted(t, c[k] + h[k])) + reach)
        if i1 <= i0:
            continue
        dist = t[i0:i1] - c[k]
        excess = np.maximum(np.abs(dist) - h[k], 0.0)
        for chans, ant, carry in groups:
            theta = np.where(dist < 0, ant * speed, carry * speed)
            w = np.exp(-theta * excess)[:, None] * dom[k, chans][None, :]
            num[i0:i1, chans] += w * tgt[k, chans][None, :]
            den[i0:i1, chans] += w
    out = np.zeros((len(t), N))
    out[:, VISEME_CHANNELS] = num[:, VISEME_CHANNELS] / den[:, VISEME_CHANNELS]
    return out


def _slow_noise(rng, n, rate, cutoff_hz) -> np.ndarray:
    x = rng.normal(0, 1, n + 200)
    y = gaussian_filter1d(x, sigma=rate / (2 * np.pi * cutoff_hz))[100:100 + n]
    return y / (y.std() + 1e-9)


def _bump(t: np.ndarray, centre: float, width: float) -> np.ndarray:
    return np.exp(-0.5 * ((t - centre) / width) ** 2)


def blink_times(phones: list[Segment], duration: float, rate_per_min: float, rng) -> list[float]:
    """Poisson blinks plus, at the onset of each pause longer than 250 ms, a blink with a chance that grows with
    the rate (rate / 40, at most 0.9)."""
    p_pause = min(0.9, rate_per_min / 40.0)
    times = []
    t = rng.exponential(60.0 / max(rate_per_min, 1e-3)) * rng.random()
    while t < duration:
        times.append(t)
        t += rng.exponential(60.0 / max(rate_per_min, 1e-3))
    for p in phones:
        s = p.start / SAMPLE_RATE
        if p.label == SIL and (p.end - p.start) > 0.25 * SAMPLE_RATE and s > 0.3 and rng.random() < p_pause:
            times.append(s + 0.05)
    times.sort()
    kept = []
    for x in times:
        if x < duration - 0.1 and (not kept or x - kept[-1] > 0.6):
            kept.append(x)
    return kept


def _blink_curve(t: np.ndarray, start: float, rng) -> np.ndarray:
    close, hold, open_ = rng.uniform(0.06, 0.1), rng.uniform(0.02, 0.05), rng.uniform(0.12, 0.2)
    y = np.zeros_like(t)
    a = (t >= start) & (t < start + close)
    y[a] = 0.5 - 0.5 * np.cos(np.pi * (t[a] - start) / close)
    b = (t >= start + close) & (t < start + close + hold)
    y[b] = 1.0
    c = (t >= start + close + hold) & (t < start + close + hold + open_)
    y[c] = 0.5 + 0.5 * np.cos(np.pi * (t[c] - start - close - hold) / open_)
    return y


def _gaze(t: np.ndarray, amp: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal and vertical gaze in degrees: fixations (mean 1.6 s) with quick saccades between them."""
    h = np.empty_like(t)
    v = np.empty_like(t)
    cur_h, cur_v = rng.normal(0, 4 * amp), rng.normal(-1, 2 * amp)
    nxt = rng.exponential(1.6)
    for i, x in enumerate(t):
        if x >= nxt:
            cur_h, cur_v = rng.normal(0, 6 * amp), rng.normal(-1, 3 * amp)
            nxt = x + rng.exponential(1.6)
        h[i], v[i] = cur_h, cur_v
    return gaussian_filter1d(h, 1.5), gaussian_filter1d(v, 1.5)


def lips_sealed(expr: np.ndarray) -> np.ndarray:
    """Per frame: True where the lips touch (mouthClose makes up jawOpen, no funnel or lip raise)."""
    e = np.asarray(expr)
    raise_ = np.maximum.reduce([e[:, INDEX[n]] for n in ("mouthUpperUpLeft", "mouthUpperUpRight",
                                                         "mouthLowerDownLeft", "mouthLowerDownRight")])
    return ((e[:, INDEX["jawOpen"]] - e[:, INDEX["mouthClose"]] <= 0.02) & (e[:, INDEX["mouthFunnel"]] <= 0.1)
            & (raise_ <= 0.1))


def closure_frames(seg: Segment, n_frames: int) -> list[int]:
    """Frames whose centre lies inside the segment, or the one nearest its middle if none does."""
    s, e = seg.start / SAMPLE_RATE * FPS - 0.5, seg.end / SAMPLE_RATE * FPS - 0.5
    frames = [f for f in range(int(np.ceil(s)), int(np.floor(e)) + 1) if 0 <= f < n_frames and s <= f <= e]
    if not frames:
        frames = [int(np.clip(round(0.5 * (s + e)), 0, n_frames - 1))]
    return frames


def expression_track(phones: list[Segment], n_frames: int, loud_db: np.ndarray, accents: list[Accent],
                     style: ExpressionStyle, identity, rng: np.random.Generator) -> tuple[np.ndarray, list[float]]:
    """[n_frames, 52] float32 in [0, 1] and the blink onset times."""
    n_sub = n_frames * SUB
    t = (np.arange(n_sub) + 0.5) / RATE
    duration = n_frames / FPS
    speed = float(np.clip(style.speed, 0.3, 3.0))
    vis = coarticulate(phones, t, speed)

    # jaw: openness x loudness x identity range
    loud = np.repeat(loud_db, SUB)[:n_sub]
    ref = float(np.percentile(loud_db, 90))
    gain = np.clip(0.6 + 0.4 * (loud - ref + 15.0) / 15.0, 0.5, 1.2)
    vis[:, INDEX["jawOpen"]] *= gain * jaw_range(identity)
    for n in ("mouthLowerDownLeft", "mouthLowerDownRight"):
        vis[:, INDEX[n]] *= gain
    vis *= style.articulation

    # emotion with slowly varying intensity, boosted on accents
    acc = np.zeros(n_sub)
    for a in accents:
        acc += a.strength * _bump(t, a.time - 0.05, 0.11)
    intensity = style.intensity * (0.85 + 0.15 * np.tanh(_slow_noise(rng, n_sub, RATE, 0.3))) + \
        0.25 * style.intensity * np.minimum(acc, 1.0)
    expr = vis + intensity[:, None] * EMOTION_OFFSETS[style.emotion][None, :]

    # brows and cheeks on pitch accents
    if style.emotion in _BROWS_DOWN_EMOTIONS:
        brow = _vec(browDown=.25)
    else:
        brow = _vec(browInnerUp=.30, browOuterUp=.25)
    cheek = _vec(cheekSquint=.12 * (1.5 if style.emotion == "happy" else 1.0))
    wide = _vec(eyeWide=.08) if style.emotion in ("surprised", "fearful") else _vec()
    expr += acc[:, None] * (style.brow_gain * brow + style.cheek_gain * cheek + wide)[None, :]

    expr += _vec(mouthSmile=style.smile_bias)[None, :]

    # asymmetry: the stronger side moves more, and the mouth shifts towards it
    a = float(np.clip(style.asymmetry, -1, 1))
    for p in _PAIRED:
        if p in ("eyeBlink", "eyeLookDown", "eyeLookUp"):
            continue
        expr[:, INDEX[p + "Left"]] *= 1 + 0.45 * a
        expr[:, INDEX[p + "Right"]] *= 1 - 0.45 * a
    talking = gaussian_filter1d(speech_mask(phones, t), 8)
    expr[:, INDEX["mouthLeft"]] += 0.08 * max(a, 0) * talking
    expr[:, INDEX["mouthRight"]] += 0.08 * max(-a, 0) * talking

    expr += identity_offsets(identity)[None, :]

    # eyes
    blinks = blink_times(phones, duration, style.blink_rate, rng)
    bl = np.zeros(n_sub)
    br = np.zeros(n_sub)
    for b in blinks:
        bl = np.maximum(bl, _blink_curve(t, b, rng))
        br = np.maximum(br, rng.uniform(0.93, 1.0) * _blink_curve(t, b + rng.uniform(0, 0.01), rng))
    for name, curve in (("eyeBlinkLeft", bl), ("eyeBlinkRight", br)):
        i = INDEX[name]
        expr[:, i] = expr[:, i] + (1.0 - expr[:, i]) * curve
    gh, gv = _gaze(t, style.gaze_amp, rng)
    expr[:, INDEX["eyeLookOutLeft"]] += np.maximum(gh, 0) / 30
    expr[:, INDEX["eyeLookInRight"]] += np.maximum(gh, 0) / 30
    expr[:, INDEX["eyeLookInLeft"]] += np.maximum(-gh, 0) / 30
    expr[:, INDEX["eyeLookOutRight"]] += np.maximum(-gh, 0) / 30
    for side in ("Left", "Right"):
        expr[:, INDEX["eyeLookUp" + side]] += np.maximum(gv, 0) / 25
        expr[:, INDEX["eyeLookDown" + side]] += np.maximum(-gv, 0) / 25

    # smoothing (faster articulators: less), then 25 fps
    non_eye = [i for i, n in enumerate(ARKIT_NAMES) if not n.startswith("eye")]
    expr[:, non_eye] = gaussian_filter1d(expr[:, non_eye], sigma=0.018 * RATE / speed, axis=0, mode="nearest")
    out = expr.reshape(n_frames, SUB, N).mean(axis=1)

    # full lip closure on every bilabial
    jo, mc, fu = INDEX["jawOpen"], INDEX["mouthClose"], INDEX["mouthFunnel"]
    raise_idx = [INDEX[n] for n in ("mouthUpperUpLeft", "mouthUpperUpRight", "mouthLowerDownLeft",
                                    "mouthLowerDownRight")]
    for p in phones:
        if p.label not in BILABIALS:
            continue
        frames = closure_frames(p, n_frames)
        for f in frames:
            out[f, jo] = min(max(out[f, jo], 0.0), 1.0)
            out[f, mc] = out[f, jo]
            out[f, fu] = min(out[f, fu], 0.08)
            out[f, raise_idx] = np.minimum(out[f, raise_idx], 0.05)
        for f in (frames[0] - 1, frames[-1] + 1):
            if 0 <= f < n_frames:
                out[f, mc] = max(out[f, mc], 0.6 * out[f, jo])
    return np.clip(out, 0.0, 1.0).astype(np.float32), blinks


def phone_index_at(phones: list[Segment], t: np.ndarray) -> np.ndarray:
    """Index of the phone covering each time in t (seconds)."""
    ends = np.array([p.end for p in phones]) / SAMPLE_RATE
    return np.clip(np.searchsorted(ends, t, side="right"), 0, len(phones) - 1)


def speech_mask(phones: list[Segment], t: np.ndarray) -> np.ndarray:
    """1.0 where a speech phone (not a pause) covers t, else 0.0."""
    is_speech = np.array([p.label != SIL for p in phones], dtype=np.float64)
    return is_speech[phone_index_at(phones, t)]
