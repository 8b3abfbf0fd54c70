"""Articulation on real recorded speech: does the mouth open with the vowels by the right amount, and close on
p/b/m? Measured on the recorded Allison prompts whose transcripts are reliable (file name, or the Asterisk prompt
list checked against the recording: corpus/allison.py) and forced-aligned by pocketsphinx on those transcripts.

    python -m adamesh_train.expression.vowels --models models/expression.onnx,profile:models/profiles/example.profile \
        --runtime target/release/adamesh --lookaheads 20,40,80 --json models/expression.vowels.json

Subsets (`heldout_groups`):
- `heldout`: reliable prompts in the fixed held-out fifth (encoder/data.py `real_heldout`): out of every training.
- `reference`: the other prompts whose transcript comes from the prompt list ("reference"). Models trained before
  these transcripts existed (speech encoder 2.0.0, expression 2.0.0) never saw them (they were "asr" then); a
  retraining with `--real-train` would.
Metrics per model (`articulation`), against the forced alignment (frame i = samples [640 i, 640 i + 640)):
- per vowel (ARPAbet, >= `MIN_FRAMES` vowel-interior frames: the frame's whole 40 ms inside the vowel, so no
  frame straddles a neighbour): mean mouth opening = the lip gap max(jawOpen - mouthClose, 0), the same quantity as
  the closure test, and mean jawOpen;
- `spearman_gap` / `spearman_jaw`: Spearman rank correlation of those means with `OPENNESS`, a canonical
  vowel-height table (IPA height of the nucleus: open AA AE AW AY 5, open-mid AO AH EH OY 4, close-mid EY OW ER 3,
  near-close IH UH 2, close IY UW 1; ties get average ranks);
- `closure_rate`: p/b/m segments during which the lip gap drops below CLOSURE_GAP (0.05) on a frame overlapping
  the segment (`closure_rate_frames`: frames whose centre is in a p/b/m, stricter: a 40 ms frame is often longer
  than the closure); `false_closure_vowels`: vowel-interior frames with a gap below it
  (`false_closure_vowels_frames`: every frame whose centre is in a vowel, transitions included).
`--runtime` also runs the Rust binary (`adamesh render --stream-windows`: bit-identical to `live`) at each
`--lookaheads` value, with the neutral face (`--profile none`), on all prompts of a subset concatenated with 1.28 s of
silence between them (longer than every model's receptive field, so the prompts do not see each other), each prompt
starting on a frame boundary; the Python models see each prompt alone, with whole-utterance features.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from ..arkit import INDEX
from ..common import log
from ..corpus.audio import read_wav, wav_bytes
from ..encoder.data import RELIABLE_TRANSCRIPTS, real_heldout
from . import data as D
from .evaluate import CLOSURE_GAP
from .tables import _setup, onnx_predictions, predictions
from .train import load_checkpoint

JAW, CLOSE = INDEX["jawOpen"], INDEX["mouthClose"]
OPENNESS = {"AA": 5, "AE": 5, "AW": 5, "AY": 5, "AO": 4, "AH": 4, "EH": 4, "OY": 4, "EY": 3, "OW": 3, "ER": 3,
            "IH": 2, "UH": 2, "IY": 1, "UW": 1}
MIN_FRAMES = 15
FRAME_SAMPLES = 640
GAP_SAMPLES = 32 * FRAME_SAMPLES  # 1.28 s of silence between concatenated prompts


def heldout_groups(rows: list[dict]) -> dict[str, list[dict]]:
    """The real-speech subsets this module measures (see the module docstring)."""
    real = [r for r in rows if r["split"] == "real" and r.get("transcript_source") in RELIABLE_TRANSCRIPTS]
    return {"heldout": [r for r in real if real_heldout(r["id"])],
            "reference": [r for r in real if not real_heldout(r["id"]) and r["transcript_source"] == "reference"]}


def segments(corpus: Path, row: dict, phones: list[str]) -> list[tuple[str, int, int]]:
    """The forced alignment of one prompt: (phone, first sample, end sample) in order."""
    with np.load(corpus / row["npz"], allow_pickle=False) as z:
        ids, st, en = z["phone_id"], z["phone_start"], z["phone_end"]
    if not (len(ids) == len(st) == len(en)) or (len(ids) and ids.max() >= len(phones)):
        raise ValueError(f"{row['npz']}: inconsistent phone arrays")
    return [(phones[int(i)], int(a), int(b)) for i, a, b in zip(ids, st, en)]


def articulation(preds: list[np.ndarray], segs: list[list[tuple[str, int, int]]]) -> dict:
    """Per-vowel opening on vowel-interior frames and its rank correlation with OPENNESS; p/b/m closure per segment
    (closed if the lip gap drops below CLOSURE_GAP on any frame overlapping it) and per frame (frame centre in the
    segment); false closure on vowel-interior frames (the frame's whole 40 ms inside the vowel) and on all frames
    whose centre is in a vowel."""
    per: dict[str, dict[str, list]] = {v: {"gap": [], "jaw": []} for v in OPENNESS}
    seg_closed, pbm_centre, vow_inner, vow_centre = [], [], [], []
    for y, ss in zip(preds, segs):
        n = len(y)
        gap = np.maximum(y[:, JAW] - y[:, CLOSE], 0.0)
        for ph, a, b in ss:
            first, last = a // FRAME_SAMPLES, min(-(-b // FRAME_SAMPLES), n)  # overlapping frames [first, last)
            centre = [i for i in range(first, last) if a <= i * FRAME_SAMPLES + FRAME_SAMPLES // 2 < b]
            inner = [i for i in range(first, last) if a <= i * FRAME_SAMPLES and (i + 1) * FRAME_SAMPLES <= b]
            if ph in ("P", "B", "M"):
                if last > first:
                    seg_closed.append(bool(gap[first:last].min() < CLOSURE_GAP))
                pbm_centre.extend(gap[centre] < CLOSURE_GAP)
            elif ph in OPENNESS:
                per[ph]["gap"].extend(gap[inner])
                per[ph]["jaw"].extend(y[inner, JAW])
                vow_inner.extend(gap[inner] < CLOSURE_GAP)
                vow_centre.extend(gap[centre] < CLOSURE_GAP)
    vowels = {v: {"frames": len(d["gap"]), "gap": float(np.mean(d["gap"])), "jaw": float(np.mean(d["jaw"]))}
              for v, d in per.items() if len(d["gap"]) >= MIN_FRAMES}
    vs = list(vowels)
    table = [OPENNESS[v] for v in vs]

    def rho(key):
        return float(spearmanr(table, [vowels[v][key] for v in vs]).statistic) if len(vs) >= 3 else float("nan")

    def rate(x):
        return float(np.mean(x)) if len(x) else float("nan")

    return {"vowels": vowels, "spearman_gap": rho("gap"), "spearman_jaw": rho("jaw"),
            "closure_rate": rate(seg_closed), "pbm_segments": len(seg_closed),
            "closure_rate_frames": rate(pbm_centre), "pbm_frames": len(pbm_centre),
            "false_closure_vowels": rate(vow_inner), "vowel_frames": len(vow_inner),
            "false_closure_vowels_frames": rate(vow_centre), "vowel_centre_frames": len(vow_centre),
            "utterances": len(preds)}


def runtime_predictions(binary: str, corpus: Path, rows: list[dict], lookahead_ms: int,
                        models_dir: str | None = None) -> list[np.ndarray]:
    """Per prompt, the blendshapes the Rust runtime streams at `lookahead_ms`: one `adamesh render
    --stream-windows` over the prompts concatenated (see the module docstring)."""
    parts, starts = [], []
    pos = 0
    for r in rows:
        x, sr = read_wav(corpus / r["wav"])
        if sr != 16000:
            raise ValueError(f"{r['wav']}: {sr} Hz, expected the corpus' 16000")
        n = -(-len(x) // FRAME_SAMPLES) * FRAME_SAMPLES + GAP_SAMPLES
        buf = np.zeros(n, np.float32)
        buf[: len(x)] = x
        parts.append(buf)
        starts.append(pos // FRAME_SAMPLES)
        pos += n
    audio = np.concatenate(parts)
    with tempfile.TemporaryDirectory() as td:
        wav, out = Path(td) / "prompts.wav", Path(td) / "out.jsonl"
        wav.write_bytes(wav_bytes(audio))
        cmd = [binary, "render", str(wav), "-o", str(out), "--stream-windows", "--quiet", "--profile", "none",
               "--lookahead-ms", str(lookahead_ms)]
        if models_dir:
            cmd += ["--models", models_dir]
        subprocess.run(cmd, check=True, capture_output=True, timeout=1800)
        lines = out.read_text().splitlines()
    header = json.loads(lines[0])
    if header.get("blendshape_names", [None] * 52)[JAW] != "jawOpen":
        raise ValueError("runtime output: unexpected blendshape order")
    frames = {}
    for line in lines[1:]:
        f = json.loads(line)
        frames[int(f["frame"])] = np.asarray(f["blendshapes"], np.float32)
    out_preds = []
    for r, s in zip(rows, starts):
        n = int(r["n_frames"])
        missing = [s + i for i in range(n) if s + i not in frames]
        if missing:
            raise ValueError(f"runtime output lacks frames {missing[:3]}... of {r['id']}")
        out_preds.append(np.stack([frames[s + i] for i in range(n)]))
    return out_preds


def evaluate(models: list[str], encoder, corpus, features, runtime: str | None, lookaheads: list[int],
             json_out, models_dir: str | None = None) -> dict:
    corpus = Path(corpus)
    enc, _, _, _ = _setup(encoder, corpus)
    phones = json.loads((corpus / "phoneset.json").read_text())["phones"]
    rows = D.corpus_rows(corpus, ("real",))
    res: dict = {"openness_table": OPENNESS, "min_frames": MIN_FRAMES, "closure_gap": CLOSURE_GAP}
    for group, grows in heldout_groups(rows).items():
        items = D.load_items(corpus, grows, enc, features)
        by_id = {it["id"]: it for it in items}
        kept = [r for r in grows if r["id"] in by_id]
        g = {"utterances": len(kept), "seconds": round(sum(r["duration_s"] for r in kept), 1)}
        res[group] = g
        if not kept:
            log(f"vowels {group}: no prompts (a corpus made before the reference transcripts?)")
            continue
        segs = [segments(corpus, r, phones) for r in kept]
        lens = [len(by_id[r["id"]]["expression"]) for r in kept]
        for m in models:
            its = [by_id[r["id"]] for r in kept]
            if m.endswith(".onnx") or m.startswith("profile:"):
                preds = onnx_predictions(m, its)
            else:  # a training checkpoint or weights file: the neutral zero point
                preds = [p[: len(it["expression"])] for p, it in zip(predictions(load_checkpoint(m)[0], its), its)]
            g[m] = articulation(preds, segs)
            log(f"vowels {group} {m}: {_short(g[m])}")
        if runtime:
            for la in lookaheads:
                preds = runtime_predictions(runtime, corpus, kept, la, models_dir)
                preds = [p[:n] for p, n in zip(preds, lens)]
                key = f"runtime {la} ms"
                g[key] = articulation(preds, segs)
                log(f"vowels {group} {key}: {_short(g[key])}")
    Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def _short(r: dict) -> str:
    return (f"spearman gap {r['spearman_gap']:.2f} jaw {r['spearman_jaw']:.2f}, closure {r['closure_rate']:.3f} "
            f"of {r['pbm_segments']} p/b/m ({r['closure_rate_frames']:.3f} of {r['pbm_frames']} frames), false vowel "
            f"closure {r['false_closure_vowels']:.3f} of {r['vowel_frames']} interior frames "
            f"({r['false_closure_vowels_frames']:.3f} of {r['vowel_centre_frames']}), {len(r['vowels'])} vowels")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--models", default="models/expression.onnx",
                   help="comma-separated exported .onnx files, profile:FILE or checkpoints (.pt / .amdb)")
    p.add_argument("--encoder", default="models/speech_encoder.onnx")
    p.add_argument("--corpus", default="data/corpus")
    p.add_argument("--features", default="data/features")
    p.add_argument("--runtime", default=None, help="the adamesh binary, to measure the runtime too")
    p.add_argument("--runtime-models", default=None, help="models folder for the binary (default: its own)")
    p.add_argument("--lookaheads", default="20,40,80", help="runtime lookaheads (ms)")
    p.add_argument("--json", default="models/expression.vowels.json")
    a = p.parse_args(argv)
    evaluate(a.models.split(","), a.encoder, a.corpus, a.features, a.runtime,
             [int(x) for x in a.lookaheads.split(",") if x], a.json, a.runtime_models)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
