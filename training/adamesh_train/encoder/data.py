"""Encoder training data: corpus utterances (training/README.md format: manifest.jsonl, wav/, arrays/ with exact
phone timings in samples), 50 Hz frame phone labels, splits, random crops and augmentation (speed = tempo+pitch,
reverb, band limits, coloured noise, gain)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import fftconvolve

from ..common import hash_fraction
from ..corpus.audio import read_wav
from ..corpus.phones import PHONES, SIL
from .mfcc import IGNORE, MFCC_HOP, SAMPLE_RATE, mfcc, mfcc_frame_of, n_mfcc_frames
from .model import HOP, RECEPTIVE_FIELD, n_frames

SIL_ID = PHONES.index(SIL)
TRAIN_SPLITS = ("train", "adapt")
REAL_HELDOUT_FRACTION = 0.2


def real_heldout(utt_id: str) -> bool:
    """A fixed fifth of the real (Allison) prompts is held out of training, by a hash of the id."""
    h = hash_fraction("encoder-heldout:" + utt_id)
    return h < REAL_HELDOUT_FRACTION


RELIABLE_TRANSCRIPTS = ("filename", "asr+filename", "reference")


def encoder_split(row: dict) -> str:
    """train | val | test_voices | test_real | real_asr | unused. Real prompts whose transcript is plain ASR
    (often wrong, training/README.md) are kept out of training and of the main figures (`real_asr`)."""
    s = row["split"]
    if s in TRAIN_SPLITS:
        return "train"
    if s == "val":
        return "val"
    if s == "test":
        return "test_voices"
    if s == "real":
        if row.get("transcript_source", "filename") not in RELIABLE_TRANSCRIPTS:
            return "real_asr"
        return "test_real" if real_heldout(row["id"]) else "train"
    return "unused"  # adapt_test: kept out so later evaluations on it stay clean


@dataclass
class Utt:
    id: str
    split: str
    voice: str
    audio: np.ndarray       # float32, 16 kHz
    phone_id: np.ndarray    # int
    phone_end: np.ndarray   # samples, exclusive
    units: np.ndarray | None = None  # MFCC k-means unit per 100 Hz frame of the clean audio (mfcc.py), lazily

    def units_at(self, positions: np.ndarray) -> np.ndarray:
        """Unit at (fractional) sample positions of the clean audio: that of the MFCC frame whose centre is
        nearest; positions outside the audio get mfcc.IGNORE."""
        pos = np.asarray(positions, np.float64)
        out = np.full(len(pos), IGNORE, np.int64)
        if self.units is None or len(self.units) == 0:
            return out
        j = np.clip(mfcc_frame_of(pos), 0, len(self.units) - 1)
        ok = (pos >= 0) & (pos < len(self.audio))
        out[ok] = self.units[j[ok]]
        return out

    def labels_at(self, positions: np.ndarray) -> np.ndarray:
        """Phone index at sample positions (positions past the end are silence)."""
        i = np.searchsorted(self.phone_end, positions, side="right")
        out = np.full(len(positions), SIL_ID, np.int64)
        ok = (i < len(self.phone_id)) & (positions >= 0)
        out[ok] = self.phone_id[i[ok]]
        return out

    def frame_labels(self) -> np.ndarray:
        """Label of each 50 Hz encoder frame: the phone at the centre of its 400-sample receptive field."""
        t = n_frames(len(self.audio))
        return self.labels_at(np.arange(t) * HOP + RECEPTIVE_FIELD // 2)


def corpus_rows(root: Path) -> list[dict]:
    """The manifest rows; for a corpus still being generated (no manifest.jsonl yet) the finished utterances'
    meta/<id>.json rows whose wav and npz exist (the generator writes meta last)."""
    root = Path(root)
    man = root / "manifest.jsonl"
    if man.exists():
        return [json.loads(l) for l in man.read_text().splitlines() if l.strip()]
    rows = []
    for p in sorted((root / "meta").glob("*.json")):
        try:
            r = json.loads(p.read_text())
        except ValueError:
            continue
        if (root / r["wav"]).exists() and (root / r["npz"]).exists():
            rows.append(r)
    return rows


def load_corpus(root: Path, splits: tuple[str, ...] | None = None, limit: int = 0,
                skip: set | None = None) -> list[Utt]:
    root = Path(root)
    out = []
    for r in corpus_rows(root):
        if skip is not None and (str(root), r["id"]) in skip:
            continue
        es = encoder_split(r)
        if splits is not None and es not in splits:
            continue
        x, sr = read_wav(root / r["wav"])
        if sr != 16000:
            raise ValueError(f"{r['wav']}: {sr} Hz, expected 16000")
        z = np.load(root / r["npz"], allow_pickle=False)
        out.append(Utt(r["id"], es, r["voice"], x.astype(np.float32), z["phone_id"].astype(np.int64),
                       z["phone_end"].astype(np.int64)))
        if limit and len(out) >= limit:
            break
    return out



def sample_training_frames(corpora, n: int, seed: int = 0, splits=("train",)) -> tuple[np.ndarray, dict]:
    """`n` MFCC frames drawn uniformly from the training audio of `corpora` (one utterance in memory at a time)."""
    rows = [(Path(c), r) for c in corpora for r in corpus_rows(Path(c)) if encoder_split(r) in splits]
    if not rows:
        raise SystemExit(f"no training utterances in {', '.join(map(str, corpora))}")
    total = sum(n_mfcc_frames(int(r["n_samples"])) for _, r in rows) if all("n_samples" in r for _, r in rows) \
        else 0
    keep_p = min(1.0, 1.5 * n / total) if total else 1.0
    rng = np.random.default_rng(seed)
    parts, seen = [], 0
    for root, r in rows:
        x, sr = read_wav(root / r["wav"])
        if sr != SAMPLE_RATE:
            raise ValueError(f"{r['wav']}: {sr} Hz, expected {SAMPLE_RATE}")
        f = mfcc(x)
        seen += len(f)
        parts.append(f[rng.random(len(f)) < keep_p] if keep_p < 1 else f)
    feats = np.concatenate(parts)
    if len(feats) > n:
        feats = feats[rng.choice(len(feats), n, replace=False)]
    return feats, {"utterances": len(rows), "frames_total": seen, "frames_sampled": len(feats),
                   "hours": seen * MFCC_HOP / SAMPLE_RATE / 3600}

# --- augmentation -------------------------------------------------------------------------------------------
def _coloured_noise(n: int, rng: np.random.Generator) -> np.ndarray:
    """White, pink or brown noise, unit RMS."""
    w = rng.standard_normal(n)
    kind = rng.integers(3)
    if kind:
        f = np.fft.rfft(w)
        k = np.arange(len(f), dtype=np.float64)
        k[0] = 1.0
        f /= k ** (0.5 * kind)
        w = np.fft.irfft(f, n)
    return (w / (np.sqrt(np.mean(w ** 2)) + 1e-12)).astype(np.float32)


def _rir(rng: np.random.Generator, sr: int = 16000) -> np.ndarray:
    rt60 = rng.uniform(0.15, 0.7)
    n = int(rt60 * sr)
    t = np.arange(n) / sr
    h = rng.standard_normal(n) * np.exp(-6.9 * t / rt60)
    h[: int(0.002 * sr)] = 0.0
    h *= rng.uniform(0.1, 0.6) / (np.sqrt(np.sum(h ** 2)) + 1e-12)
    h[0] = 1.0
    return h.astype(np.float32)


def _band(x: np.ndarray, rng: np.random.Generator, sr: int = 16000) -> np.ndarray:
    f = np.fft.rfft(x)
    hz = np.fft.rfftfreq(len(x), 1 / sr)
    if rng.random() < 0.4:  # telephone band
        lo, hi = rng.uniform(200, 400), rng.uniform(3200, 3800)
    else:
        lo, hi = rng.uniform(0, 150), rng.uniform(2500, 7500)
    m = ((hz >= lo) & (hz <= hi)).astype(np.float64)
    return np.fft.irfft(f * m, len(x)).astype(np.float32)


@dataclass
class AugConfig:
    p_speed: float = 0.5
    speed: tuple = (0.9, 1.1)
    p_reverb: float = 0.3
    p_band: float = 0.3
    p_noise: float = 0.5
    snr_db: tuple = (0.0, 35.0)
    level_db: tuple = (-42.0, -12.0)


def sample_crop(u: Utt, length: int, rng: np.random.Generator, aug: AugConfig | None, with_units: bool = False):
    """A crop of `length` samples (zero padded) and its frame labels; augmented if `aug`. With `with_units`
    (u.units set) also the MFCC unit targets of its frames, re-timed like the labels (the units come from the
    clean audio; the random draws are the same with or without them)."""
    f = 1.0
    if aug is not None and rng.random() < aug.p_speed:
        f = float(rng.uniform(*aug.speed))  # >1 = faster: the crop reads length*f source samples
    src_len = int(np.ceil(length * f)) + 1
    n = len(u.audio)
    start = int(rng.integers(0, max(1, n - src_len + 1))) if n > src_len else 0
    seg = u.audio[start:start + src_len]
    seg = np.pad(seg, (0, src_len - len(seg)))
    if f != 1.0:
        pos = np.arange(length) * f
        x = np.interp(pos, np.arange(src_len), seg).astype(np.float32)
    else:
        x = seg[:length].copy()
    t = n_frames(length)
    centres = start + (np.arange(t) * HOP + RECEPTIVE_FIELD // 2) * f
    y = u.labels_at(np.round(centres).astype(np.int64))
    if aug is not None:
        x = augment(x, rng, aug)
    if with_units:
        return x, y, u.units_at(centres)
    return x, y


def augment(x: np.ndarray, rng: np.random.Generator, aug: AugConfig) -> np.ndarray:
    n = len(x)
    if rng.random() < aug.p_reverb:
        x = fftconvolve(x, _rir(rng))[:n].astype(np.float32)
    if rng.random() < aug.p_band:
        x = _band(x, rng)
    rms = float(np.sqrt(np.mean(x ** 2))) + 1e-8
    if rng.random() < aug.p_noise:
        snr = rng.uniform(*aug.snr_db)
        x = x + _coloured_noise(n, rng) * rms * 10 ** (-snr / 20)
        rms = float(np.sqrt(np.mean(x ** 2))) + 1e-8
    level = 10 ** (rng.uniform(*aug.level_db) / 20)
    x = x * (level / rms)
    return np.clip(x, -1.0, 1.0).astype(np.float32)


def batch(utts: list[Utt], size: int, length: int, rng: np.random.Generator, aug: AugConfig | None,
          weights: np.ndarray | None = None, units=None):
    """(x [B, length], y [B, T]); with `units` (an mfcc.Units) also the unit targets z [B, T] (computed once per
    utterance on its clean audio, cached in Utt.units)."""
    idx = rng.choice(len(utts), size=size, p=weights)
    if units is None:
        xs, ys = zip(*(sample_crop(utts[i], length, rng, aug) for i in idx))
        return np.stack(xs), np.stack(ys)
    for i in idx:
        if utts[i].units is None:
            utts[i].units = units.assign(utts[i].audio)
    xs, ys, zs = zip(*(sample_crop(utts[i], length, rng, aug, with_units=True) for i in idx))
    return np.stack(xs), np.stack(ys), np.stack(zs)


def span_mask(rng: np.random.Generator, batch_size: int, t: int, prob: float = 0.08, span: int = 10) -> np.ndarray:
    """HuBERT/wav2vec 2.0 span masks [B, T] bool: per sequence round(prob * T) (stochastically) start frames drawn
    without replacement from [0, T - span], each masking `span` frames; spans may overlap, so the expected masked
    fraction is about 1 - (1 - prob) ** span (0.57 for 0.08 and 10)."""
    m = np.zeros((batch_size, t), bool)
    n_start = t - span + 1
    if n_start <= 0 or prob <= 0:
        return m
    for b in range(batch_size):
        k = min(n_start, int(prob * t + rng.random()))
        for s in rng.choice(n_start, k, replace=False):
            m[b, s:s + span] = True
    return m
