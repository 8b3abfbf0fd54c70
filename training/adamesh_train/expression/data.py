"""Data for the expression adapter: corpus rows, cached encoder features, reference tracks (LiveLink CSV / JSONL).

Features: the speech encoder is a parameter (any ONNX file of the runtime's `speech_encoder` contract). Its
features for each utterance are computed once with onnxruntime (1 thread) and cached as float32 .npy under
data/features/<first 16 hex of the encoder's sha256>/<utterance id>.npy.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from ..arkit import ARKIT_NAMES, FPS, SAMPLE_RATE
from ..common import hash_int, ort_session, sha256_file
from ..corpus.audio import read_wav
from ..corpus.phones import PHONES
from ..encoder.data import AugConfig, augment

VOWELS = ("AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW", "OY", "UH", "UW")
BILABIALS = ("P", "B", "M")


def corpus_rows(corpus: Path | str, splits=None) -> list[dict]:
    """Manifest rows (manifest.jsonl, or meta/*.json while a generation is still running), sorted by id."""
    corpus = Path(corpus)
    man = corpus / "manifest.jsonl"
    if man.exists():
        rows = [json.loads(l) for l in man.read_text(encoding="utf-8").splitlines() if l.strip()]
    else:
        rows = []
        for p in sorted((corpus / "meta").glob("*.json")):
            try:
                rows.append(json.loads(p.read_text(encoding="utf-8")))
            except (json.JSONDecodeError, OSError):
                continue  # being written
        rows = [r for r in rows if (corpus / r["npz"]).exists() and (corpus / r["wav"]).exists()]
    if splits is not None:
        rows = [r for r in rows if r["split"] in set(splits)]
    return sorted(rows, key=lambda r: r["id"])


def phone_sets(corpus: Path | str) -> tuple[np.ndarray, np.ndarray]:
    ps = Path(corpus) / "phoneset.json"
    if ps.exists():
        phones = json.loads(ps.read_text())["phones"]
    else:  # written at the end of a generation run; the phone set is the same for every corpus
        phones = PHONES
    return (np.array([p in BILABIALS for p in phones]), np.array([p in VOWELS for p in phones]))


class Encoder:
    """An ONNX speech encoder of the runtime contract, run with onnxruntime on one thread."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        self.sess = ort_session(self.path)
        meta = self.sess.get_modelmeta().custom_metadata_map
        if meta.get("role") != "speech_encoder":
            raise ValueError(f"{self.path}: role is {meta.get('role')!r}, expected speech_encoder")
        self.meta = meta
        self.feature_dim = int(meta["feature_dim"])
        self.sha256 = sha256_file(self.path)

    def __call__(self, audio: np.ndarray) -> np.ndarray:
        y = self.sess.run(None, {"input_values": audio.astype(np.float32)[None]})[0][0]
        return y.astype(np.float32)


def feature_dir(root: Path | str, enc: Encoder) -> Path:
    return Path(root) / enc.sha256[:16]


def cached_features(corpus: Path, row: dict, enc: Encoder, root: Path) -> np.ndarray:
    d = feature_dir(root, enc)
    p = d / f"{row['id']}.npy"
    if p.exists():
        return np.load(p, allow_pickle=False)
    x, sr = read_wav(corpus / row["wav"])
    assert sr == SAMPLE_RATE
    f = enc(x)
    d.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp.npy")
    np.save(tmp, f)
    tmp.replace(p)
    (d / "encoder.json").write_text(json.dumps({"encoder": str(enc.path), "sha256": enc.sha256,
                                                 "feature_dim": enc.feature_dim}))
    return f


# ---- augmented features (v1.2: robustness to real recordings) ------------------------------------------------

def feature_aug_config():
    """Augmentation of the expression model's training audio: the encoder's reverberation, band limits (40 % of
    them telephone band), coloured noise and gain, but no tempo / pitch change (the face track's timing must stay
    exact). Band limits are drawn more often than for the encoder (real speech here is 8 kHz telephone audio)."""
    return AugConfig(p_speed=0.0, p_reverb=0.3, p_band=0.6, p_noise=0.5, snr_db=(5.0, 35.0), level_db=(-36.0, -14.0))


def augmented_audio(x: np.ndarray, utt_id: str, copy: int) -> np.ndarray:
    """Copy `copy` (1, 2, ...) of an utterance's audio, augmented; deterministic in (id, copy)."""
    seed = hash_int(f"expression-aug:{copy}:{utt_id}", 8)
    return augment(x.astype(np.float32), np.random.default_rng(seed), feature_aug_config())


def cached_aug_features(corpus: Path, row: dict, enc: Encoder, root: Path, copy: int) -> np.ndarray:
    """Encoder features of augmented copy `copy` of an utterance, cached under <features>/<sha16>/aug<copy>/."""
    d = feature_dir(root, enc) / f"aug{copy}"
    p = d / f"{row['id']}.npy"
    if p.exists():
        return np.load(p, allow_pickle=False)
    x, sr = read_wav(corpus / row["wav"])
    assert sr == SAMPLE_RATE
    f = enc(augmented_audio(x, row["id"], copy))
    d.mkdir(parents=True, exist_ok=True)
    tmp = p.with_suffix(".tmp.npy")
    np.save(tmp, f)
    tmp.replace(p)
    return f


def first_seconds(clips, seconds: float, min_frames: int = 8):
    """The first `seconds` of (features [2T, D], track [T, 52]) clips, in order: whole clips, then the head of the
    clip that reaches the limit (dropped if shorter than `min_frames` frames). For the adaptation-data curve and
    `--max-seconds`."""
    out, left = [], int(round(seconds * FPS))
    for f, t in clips:
        if left <= 0:
            break
        n = min(left, len(t))
        if n >= min_frames:
            out.append((f[: 2 * n], t[:n]))
        left -= n
    return out


def align(features: np.ndarray, expression: np.ndarray):
    """50 Hz features [F, D] and 25 fps targets [T, 52] -> (features [2n, D], targets [n, 52]), n = min(F//2, T)."""
    n = min(features.shape[0] // 2, expression.shape[0])
    return features[: 2 * n], expression[:n]


def load_items(corpus: Path | str, rows: list[dict], enc: Encoder, feature_root: Path | str, log=None,
               aug_copies: int = 0) -> list[dict]:
    """Per utterance: features, expression, frame_phone, persona, split, id; with `aug_copies` > 0 also
    `feature_variants` = [clean, augmented copy 1, ...] (same length; training picks one per crop)."""
    corpus, feature_root = Path(corpus), Path(feature_root)
    items = []
    for k, r in enumerate(rows):
        f = cached_features(corpus, r, enc, feature_root)
        with np.load(corpus / r["npz"], allow_pickle=False) as z:
            e, fp = z["expression"].astype(np.float32), z["frame_phone"]
        f, e = align(f, e)
        if e.shape[0] < 8:
            continue
        it = {"id": r["id"], "persona": r["persona"], "split": r["split"], "features": f,
              "expression": e, "frame_phone": fp[: e.shape[0]].astype(np.int64)}
        if aug_copies > 0:
            it["feature_variants"] = [f] + [
                cached_aug_features(corpus, r, enc, feature_root, c)[: f.shape[0]] for c in range(1, aug_copies + 1)]
        items.append(it)
        if log and (k + 1) % 250 == 0:
            log(f"features: {k + 1}/{len(rows)}")
    return items


# ---- reference tracks ---------------------------------------------------------------------------------------

def _livelink_name(name: str) -> str:
    return name[0].upper() + name[1:]


def _timecode_seconds(tc: str, fps: float) -> float:
    hh, mm, ss, rest = tc.split(":")
    ff = float(rest)
    return int(hh) * 3600 + int(mm) * 60 + int(ss) + ff / fps


def resample(track: np.ndarray, times: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Linear resampling of [N, C] samples at `times` (s) onto frame centres of a 25 fps grid from time 0."""
    t0 = times[0]
    n = max(1, int(np.floor((times[-1] - t0) * fps + 1e-6)) + 1)
    grid = t0 + np.arange(n) / fps
    return np.stack([np.interp(grid, times, track[:, c]) for c in range(track.shape[1])], 1).astype(np.float32)


def read_track(path: Path | str, csv_fps: float | None = None) -> np.ndarray:
    """A reference face track -> [T, 52] ARKit weights at 25 fps.

    - `.jsonl`: the runtime's JSON Lines (src/sink/jsonl.rs): header with fps and blendshape_names, then frames.
    - `.csv`: LiveLink Face layout (Timecode, BlendShapeCount, UpperCamelCase ARKit columns, ...). The frame rate is
      `csv_fps`, else inferred from the largest timecode frame field + 1 rounded to 24/25/30/50/60.
    """
    path = Path(path)
    if path.suffix in (".jsonl", ".json"):
        lines = [json.loads(l) for l in path.read_text(encoding="utf-8").splitlines() if l.strip()]
        head, frames = lines[0], lines[1:]
        names = head.get("blendshape_names")
        if head.get("format") != "adamesh-animation" or names is None or len(names) != 52:
            raise ValueError(f"{path}: not an adamesh-animation JSONL (header {head})")
        fps = float(head["fps"])
        col = [names.index(n) for n in ARKIT_NAMES]
        w = np.array([[fr["blendshapes"][c] for c in col] for fr in frames], np.float32)
        times = np.array([fr.get("time", i / fps) for i, fr in enumerate(frames)], np.float64)
    elif path.suffix == ".csv":
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        header, data = rows[0], [r for r in rows[1:] if r]
        idx = {h.strip(): i for i, h in enumerate(header)}
        missing = [n for n in ARKIT_NAMES if _livelink_name(n) not in idx]
        if missing:
            raise ValueError(f"{path}: LiveLink CSV lacks columns {missing[:5]}...")
        w = np.array([[float(r[idx[_livelink_name(n)]]) for n in ARKIT_NAMES] for r in data], np.float32)
        tcs = [r[idx["Timecode"]] for r in data] if "Timecode" in idx else None
        if csv_fps is None:
            if tcs:
                top = max(int(float(t.split(":")[3])) for t in tcs) + 1
                csv_fps = min((24, 25, 30, 50, 60), key=lambda c: abs(c - top))
            else:
                csv_fps = 60.0
        if tcs:
            times = np.array([_timecode_seconds(t, csv_fps) for t in tcs])
            if np.any(np.diff(times) <= 0):
                times = np.arange(len(data)) / csv_fps
        else:
            times = np.arange(len(data)) / csv_fps
    else:
        raise ValueError(f"{path}: unknown track format (use .csv LiveLink Face or .jsonl)")
    if len(w) < 2:
        raise ValueError(f"{path}: fewer than 2 frames")
    return np.clip(resample(w, times), 0.0, 1.0)


def write_jsonl_track(path: Path | str, track: np.ndarray, fps: float = FPS) -> None:
    """Writes [T, 52] in the runtime's JSONL layout (tests, tools)."""
    with open(path, "w", encoding="utf-8") as f:
        f.write(json.dumps({"format": "adamesh-animation", "version": 1, "fps": fps,
                            "blendshape_names": list(ARKIT_NAMES), "head_units": "degrees"}) + "\n")
        for i, row in enumerate(track):
            f.write(json.dumps({"frame": i, "time": i / fps, "blendshapes": [float(v) for v in row],
                                "head": {"pitch": 0.0, "yaw": 0.0, "roll": 0.0}, "latency_ms": None}) + "\n")


def write_livelink_csv(path: Path | str, track: np.ndarray, fps: float = FPS) -> None:
    cols = ["Timecode", "BlendShapeCount"] + [_livelink_name(n) for n in ARKIT_NAMES] + [
        "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw",
        "RightEyePitch", "RightEyeRoll"]
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i, row in enumerate(track):
            s = i / fps
            whole = int(s)
            ff = int(round((s - whole) * fps * 1000)) / 1000
            tc = f"{whole // 3600:02d}:{(whole // 60) % 60:02d}:{whole % 60:02d}:{ff:06.3f}"
            w.writerow([tc, 52] + [f"{v:.6f}" for v in row] + ["0"] * 9)
