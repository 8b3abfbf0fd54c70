"""A reference pair (speech WAV + face track with head pose) for `adamesh profile create`, cut from a corpus
persona's clips: the clips of `--split` concatenated in id order, each cut to whole 25 fps frames (640 samples),
up to `--seconds`. The track is the project's JSONL (52 ARKit weights + head pitch/yaw/roll in degrees).

    python -m adamesh_train.reference --corpus data/corpus --persona ps026 --out models/profiles/default.ref
    -> default.ref.wav, default.ref.jsonl
"""
from __future__ import annotations

import json
import wave
from pathlib import Path

import numpy as np

from .arkit import ARKIT_NAMES
from .corpus.audio import read_wav
from .expression.data import corpus_rows

FPS = 25
HOP = 640


def make(corpus: Path, persona: str, out: Path, split: str = "adapt", seconds: float = 12.0) -> dict:
    rows = [r for r in corpus_rows(corpus, [split]) if r.get("persona") == persona]
    if not rows:
        raise SystemExit(f"no {split} clips of persona {persona} in {corpus}")
    audio, weights, pose, used = [], [], [], []
    total = 0
    for r in sorted(rows, key=lambda r: r["id"]):
        x, sr = read_wav(corpus / r["wav"])
        if sr != 16000:
            raise SystemExit(f"{r['wav']}: {sr} Hz")
        with np.load(corpus / r["npz"]) as z:
            e, p = z["expression"].astype(np.float32), z["pose"].astype(np.float32)
        n = min(len(x) // HOP, len(e), len(p))
        n = min(n, int(seconds * FPS) - total)
        if n <= 0:
            break
        audio.append(x[: n * HOP])
        weights.append(e[:n])
        pose.append(p[:n])
        used.append(r["id"])
        total += n
    a = np.concatenate(audio)
    w, p = np.concatenate(weights), np.concatenate(pose)
    out.parent.mkdir(parents=True, exist_ok=True)
    wav_path, track_path = out.with_name(out.name + ".wav"), out.with_name(out.name + ".jsonl")
    with wave.open(str(wav_path), "wb") as f:
        f.setnchannels(1)
        f.setsampwidth(2)
        f.setframerate(16000)
        f.writeframes((np.clip(a, -1, 1) * 32767).astype("<i2").tobytes())
    with open(track_path, "w", encoding="utf-8") as f:
        f.write(json.dumps({"format": "adamesh-animation", "version": 1, "fps": float(FPS),
                            "blendshape_names": list(ARKIT_NAMES), "head_units": "degrees",
                            "source": {"corpus": str(corpus), "persona": persona, "clips": used}}) + "\n")
        for i in range(len(w)):
            f.write(json.dumps({"frame": i, "time": i / FPS, "blendshapes": [round(float(v), 6) for v in w[i]],
                                "head": {"pitch": round(float(p[i, 0]), 4), "yaw": round(float(p[i, 1]), 4),
                                         "roll": round(float(p[i, 2]), 4)}, "latency_ms": None}) + "\n")
    return {"wav": str(wav_path), "track": str(track_path), "seconds": len(a) / 16000, "clips": used}


if __name__ == "__main__":  # python -m adamesh_train.reference = python -m adamesh_train reference
    from .__main__ import run

    run("reference")
