"""One utterance as a PNG: waveform with the phone segmentation, mouth and upper-face blendshape curves, and
head pose with the semantic/prosodic events, all on the same time axis."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..arkit import FPS, INDEX, SAMPLE_RATE
from .audio import read_wav
from .phones import BILABIALS, PHONES, SIL

MOUTH = ("jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthStretchLeft", "mouthRollLower",
         "mouthPressLeft")
UPPER = ("eyeBlinkLeft", "browInnerUp", "browOuterUpLeft", "browDownLeft", "mouthSmileLeft", "mouthFrownLeft",
         "cheekSquintLeft")
_EVENT_COLORS = {"nod": "tab:green", "shake": "tab:red", "tilt": "tab:purple", "beat": "tab:orange"}


def load_row(corpus: Path, utt: str) -> dict:
    with open(corpus / "manifest.jsonl", encoding="utf-8") as f:
        for line in f:
            row = json.loads(line)
            if row["id"] == utt:
                return row
    raise KeyError(f"utterance {utt!r} is not in {corpus / 'manifest.jsonl'}")


def plot_utterance(corpus: Path, utt: str, out: Path) -> Path:
    import matplotlib  # optional: only the figure needs it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    row = load_row(corpus, utt)
    z = np.load(corpus / row["npz"], allow_pickle=False)
    x, _ = read_wav(corpus / row["wav"])
    t_audio = np.arange(len(x)) / SAMPLE_RATE
    tf = (np.arange(row["n_frames"]) + 0.5) / FPS
    expr, pose = z["expression"], z["pose"]
    starts, ends = z["phone_start"] / SAMPLE_RATE, z["phone_end"] / SAMPLE_RATE
    labels = [PHONES[i] for i in z["phone_id"]]

    fig, axes = plt.subplots(4, 1, figsize=(12, 8.5), sharex=True,
                             gridspec_kw={"height_ratios": [1.1, 1.4, 1.2, 1.3]})
    title = (f"{row['id']}  voice={row['voice']}  persona={row['persona']} ({row['persona_kind']}, "
             f"{row['emotion']}, pose {row['pose_archetype']})\n\"{row['text']}\"")
    fig.suptitle(title, fontsize=9)
    ax = axes[0]
    ax.plot(t_audio, x, lw=0.4, color="0.3")
    for s, e, lab in zip(starts, ends, labels):
        ax.axvline(s, color="0.75", lw=0.5)
        if lab != SIL:
            ax.text(0.5 * (s + e), 0.9 * max(np.abs(x).max(), 1e-3), lab, ha="center", va="top", fontsize=6,
                    color="tab:red" if lab in BILABIALS else "black")
    for w, s, e in zip(z["word_text"], z["word_start"] / SAMPLE_RATE, z["word_end"] / SAMPLE_RATE):
        ax.text(0.5 * (s + e), -0.95 * max(np.abs(x).max(), 1e-3), str(w), ha="center", va="bottom", fontsize=7,
                color="tab:blue")
    for a in z["accent_time"]:
        ax.axvline(a, color="tab:orange", lw=1.0, ls="--")
    ax.set_ylabel("audio\nphones, words,\naccents (--)", fontsize=8)

    for ax, names, ylabel in ((axes[1], MOUTH, "mouth"), (axes[2], UPPER, "eyes, brows,\nsmile, cheeks")):
        for n in names:
            ax.plot(tf, expr[:, INDEX[n]], lw=1.1, label=n)
        for s, e, lab in zip(starts, ends, labels):
            if lab in BILABIALS:
                ax.axvspan(s, e, color="tab:red", alpha=0.12, lw=0)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(ylabel + " (ARKit)", fontsize=8)
        ax.legend(fontsize=6, ncol=4, loc="upper right")
    axes[1].text(0.005, 0.92, "shaded: p/b/m", transform=axes[1].transAxes, fontsize=7, color="tab:red")

    ax = axes[3]
    for k, n in enumerate(("pitch", "yaw", "roll")):
        ax.plot(tf, pose[:, k], lw=1.2, label=n)
    for kind, s, e in zip(z["event_kind"], z["event_start"], z["event_end"]):
        if str(kind) in _EVENT_COLORS:
            ax.axvspan(s, e, color=_EVENT_COLORS[str(kind)], alpha=0.12, lw=0)
            ax.text(s, 0.02, str(kind), fontsize=6, color=_EVENT_COLORS[str(kind)], transform=ax.get_xaxis_transform())
    ax.set_ylabel("head pose (deg)", fontsize=8)
    ax.set_xlabel("time (s)")
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    for a in axes:
        a.tick_params(labelsize=7)
        a.set_xlim(0, len(x) / SAMPLE_RATE)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out
