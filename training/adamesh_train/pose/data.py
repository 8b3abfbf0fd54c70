"""Pose adapter data: per utterance the 25 fps pose track, the cached 50 Hz encoder features, the log-mel (pose/mel.py),
the persona, its pose archetype (the style family) and the split.

Encoder features come from the cache `data/features/<encoder sha256[:16]>/<id>.npy` (`ensure_features` fills it,
as `python -m adamesh_train.expression cache-features` does); `load_items` stops with that command when a split has
none cached and warns when it skips some.

Alignment: n = min(F // 2, T, M // 2) 25 fps frames (F encoder frames, M mel frames, T pose frames), truncated to a
multiple of w: N = n // w tokens, pose[: N w], features[: 2 N w], mel[: 2 N w]. Token n covers pose frames
[n w, (n + 1) w) = encoder / mel frames [2 n w, 2 (n + 1) w).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..common import sha256_file
from ..corpus.audio import read_wav
from ..expression.data import Encoder, cached_features, corpus_rows
from .mel import N_MELS, log_mel

SHIPPED_ENCODER = Path("models/speech_encoder.onnx")  # relative to the repository root


def shipped_encoder_sha(path: Path | str | None = None) -> str:
    """sha256 of the speech encoder the pose models are trained on / shipped with (default: the bundled file,
    models/speech_encoder.onnx under the working directory, else under this checkout's root). Its first 16 hex
    digits name the feature cache folder (expression/data.py)."""
    if path is None:
        path = SHIPPED_ENCODER if SHIPPED_ENCODER.exists() else Path(__file__).resolve().parents[3] / SHIPPED_ENCODER
    return sha256_file(path)


def persona_table(corpus: Path | str) -> dict:
    p = json.loads((Path(corpus) / "personas.json").read_text())["personas"]
    if isinstance(p, list):
        p = {x["id"]: x for x in p}
    return p


def archetype_of(persona: dict) -> str:
    ps = persona.get("pose_style") or persona.get("pose") or {}
    return ps.get("archetype", "?")


def cache_command(splits) -> str:
    return ("python -m adamesh_train.expression cache-features --encoder models/speech_encoder.onnx --splits "
            + ",".join(splits))


def ensure_features(corpus, splits, feature_root="data/features", encoder=None, log=None) -> int:
    """Encodes (with `encoder`, default the shipped models/speech_encoder.onnx) every utterance of `splits` whose
    features are not in the cache yet, the same files `cache_command(splits)` writes; returns how many."""
    enc_path = Path(encoder) if encoder else (SHIPPED_ENCODER if SHIPPED_ENCODER.exists()
                                               else Path(__file__).resolve().parents[3] / SHIPPED_ENCODER)
    fdir = Path(feature_root) / shipped_encoder_sha(enc_path)[:16]
    missing = [r for r in corpus_rows(corpus, splits) if not (fdir / f"{r['id']}.npy").exists()]
    if not missing:
        return 0
    if log:
        log(f"encoding {len(missing)} utterances of {','.join(splits)} into {fdir} (as `{cache_command(splits)}`)")
    enc = Encoder(enc_path)
    for k, r in enumerate(missing):
        cached_features(Path(corpus), r, enc, Path(feature_root))
        if log and (k + 1) % 500 == 0:
            log(f"features: {k + 1}/{len(missing)}")
    return len(missing)


def load_items(corpus, splits, w: int, feature_root="data/features", mel_cache="data/checkpoints/pose/mel",
               encoder_sha=None, log=None, limit=None) -> list[dict]:
    corpus = Path(corpus)
    encoder_sha = encoder_sha or shipped_encoder_sha()
    fdir = Path(feature_root) / encoder_sha[:16]
    mdir = Path(mel_cache) if mel_cache else None
    if mdir:
        mdir.mkdir(parents=True, exist_ok=True)
    rows = corpus_rows(corpus, splits)
    if limit:
        rows = rows[:limit]
    items, uncached = [], 0
    for k, r in enumerate(rows):
        fp = fdir / f"{r['id']}.npy"
        if not fp.exists():
            uncached += 1
            continue
        f = np.load(fp, allow_pickle=False)
        mp = mdir / f"{r['id']}.npy" if mdir else None
        if mp is not None and mp.exists():
            m = np.load(mp)
        else:
            x, sr = read_wav(corpus / r["wav"])
            m = log_mel(x, N_MELS)
            if mp is not None:
                tmp = mp.with_suffix(f".{os.getpid()}.tmp.npy")
                np.save(tmp, m)
                os.replace(tmp, mp)
        with np.load(corpus / r["npz"], allow_pickle=False) as z:
            pose = z["pose"].astype(np.float32)
        n = min(f.shape[0] // 2, pose.shape[0], m.shape[0] // 2)
        N = n // w
        if N < 4:
            continue
        items.append({"id": r["id"], "persona": r["persona"], "split": r["split"],
                      "archetype": r.get("pose_archetype", "?"), "pose": pose[: N * w],
                      "features": f[: 2 * N * w].astype(np.float32), "mel": m[: 2 * N * w], "wav": r["wav"],
                      "n_samples": r["n_samples"]})
        if log and (k + 1) % 500 == 0:
            log(f"data: {k + 1}/{len(rows)}")
    if rows and not items:
        raise SystemExit(f"no {','.join(splits)} utterance of {corpus} has cached encoder features in {fdir} "
                         f"({uncached} of {len(rows)} uncached); build them with: {cache_command(splits)}")
    if uncached and log:
        log(f"warning: {uncached} of {len(rows)} {','.join(splits)} utterances skipped (no cached features in "
            f"{fdir}; `{cache_command(splits)}` builds them)")
    return items
