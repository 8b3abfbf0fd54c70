"""Reading the corpus: the manifest, one utterance's arrays and audio, and frame-level phone labels at any frame
rate (25 fps for the face, 50 Hz for a HuBERT-like encoder)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..arkit import SAMPLE_RATE
from .audio import read_wav
from .personas import Persona


def load_manifest(corpus: Path | str, split: str | None = None) -> list[dict]:
    rows = []
    with open(Path(corpus) / "manifest.jsonl", encoding="utf-8") as f:
        for line in f:
            row = json.loads(line)
            if split is None or row["split"] == split:
                rows.append(row)
    return rows


def load_personas(corpus: Path | str) -> dict[str, Persona]:
    data = json.loads((Path(corpus) / "personas.json").read_text(encoding="utf-8"))
    return {d["id"]: Persona.from_json(d) for d in data["personas"]}


def load_utterance(corpus: Path | str, row: dict, audio: bool = True) -> dict:
    """The npz arrays as a dict (plus 'audio', float32 16 kHz, when asked)."""
    corpus = Path(corpus)
    with np.load(corpus / row["npz"], allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    if audio:
        x, sr = read_wav(corpus / row["wav"])
        if sr != SAMPLE_RATE:
            raise ValueError(f"{row['wav']}: {sr} Hz, expected {SAMPLE_RATE}")
        out["audio"] = x
    return out


def frame_labels(utt: dict, n_samples: int, rate: float) -> np.ndarray:
    """Phone id (index into phoneset.json 'phones') at the centre of each frame of the given rate; frame i
    covers [i / rate, (i + 1) / rate) seconds, ceil(duration * rate) frames."""
    hop = SAMPLE_RATE / rate
    n = int(np.ceil(n_samples / hop - 1e-9))
    centres = (np.arange(n) + 0.5) * hop
    idx = np.clip(np.searchsorted(utt["phone_end"], centres, side="right"), 0, len(utt["phone_id"]) - 1)
    return utt["phone_id"][idx].astype(np.int16)
