"""Rust-made vs toolkit-made profiles on corpus adapt personas (issue 14's equivalence table).

    python -m adamesh_train.expression.parity --personas ps009,ps028,ps001 --seeds 0,1 \
        --adamesh target/release/adamesh --json models/expression_parity.json

Per persona, the `adapt` split's utterances are joined into one reference (a 16 kHz WAV, each utterance padded or
cut to its track's 640 samples per frame so audio and track stay aligned, and the runtime's JSONL track with the
ground-truth weights and head pose) in `--work`. Both implementations then adapt the bundled model on that same
reference, each by its own command, nothing shared but the files:
- the toolkit: `python -m adamesh_train.expression adapt --audio ref.wav --track ref.jsonl --seed S`
- the binary: `adamesh --profile none profile create --audio ref.wav --track ref.jsonl --seed S`
with the same steps (60) and a time limit high enough that neither stops early. Each profile is evaluated the way
the runtime runs it (its embedded merged ONNX with its identity / style vectors, `tables.onnx_predictions`) on the
persona's held-out `adapt_test` sentences: L1 of the weights, LVE (mm) and the lip metrics of `tables`.
The two implementations draw different random numbers (crop starts, initial branches, dropout masks), so several
seeds show how far apart two runs of the same implementation already are.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from scipy.io import wavfile

from ..arkit import ARKIT_NAMES, SAMPLE_RATE
from ..common import log, torch_threads
from ..corpus.audio import read_wav
from . import data as D
from .tables import Mesh, all_metrics, onnx_predictions

FPS = 25
HOP = SAMPLE_RATE // FPS
KEYS = ("l1", "lve_mm", "eve_mm", "closure_rate", "vowel_jaw_ratio", "offset_ms")


def reference_files(corpus: Path, persona: str, out_dir: Path) -> dict:
    """The persona's adapt split joined into `ref.wav` + `ref.jsonl` under `out_dir`; returns their paths and
    length."""
    rows = [r for r in D.corpus_rows(corpus, ("adapt",)) if r["persona"] == persona]
    if not rows:
        raise SystemExit(f"no adapt utterances of persona {persona} in {corpus}")
    audio, expr, pose = [], [], []
    for r in rows:
        x, sr = read_wav(corpus / r["wav"])
        if sr != SAMPLE_RATE:
            raise SystemExit(f"{r['wav']}: {sr} Hz, expected {SAMPLE_RATE}")
        with np.load(corpus / r["npz"], allow_pickle=False) as z:
            e, p = z["expression"].astype(np.float32), z["pose"].astype(np.float32)
        n = len(e)
        a = np.zeros(n * HOP, np.float32)
        a[: min(len(x), n * HOP)] = x[: n * HOP]
        audio.append(a)
        expr.append(e)
        pose.append(p)
    audio, expr, pose = np.concatenate(audio), np.concatenate(expr), np.concatenate(pose)
    out_dir.mkdir(parents=True, exist_ok=True)
    wav = out_dir / "ref.wav"
    wavfile.write(wav, SAMPLE_RATE, np.clip(audio * 32767.0, -32768, 32767).astype(np.int16))
    track = out_dir / "ref.jsonl"
    lines = [json.dumps({"format": "adamesh-animation", "version": 1, "fps": float(FPS),
                         "blendshape_names": list(ARKIT_NAMES), "head_units": "degrees"})]
    for i, (e, p) in enumerate(zip(expr, pose)):
        lines.append(json.dumps({"frame": i, "time": i / FPS, "blendshapes": [round(float(v), 6) for v in e],
                                 "head": {"pitch": float(p[0]), "yaw": float(p[1]), "roll": float(p[2])}}))
    track.write_text("\n".join(lines) + "\n")
    return {"wav": wav, "track": track, "seconds": len(expr) / FPS, "utterances": len(rows)}


def _run(cmd: list[str], log_path: Path) -> float:
    t0 = time.time()
    with open(log_path, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed ({r.returncode}); see {log_path}")
    return time.time() - t0


def make_profiles(ref: dict, out_dir: Path, seed: int, adamesh: Path, models: Path, steps: int,
                  time_limit: float, reuse: bool = False) -> dict:
    """Both implementations' profiles of one reference and seed; returns their paths and wall seconds. With
    `reuse`, profiles an earlier run made with the same settings (`made-s{seed}.json` beside them) are kept."""
    tk = out_dir / f"toolkit-s{seed}.profile"
    rs = out_dir / f"rust-s{seed}.profile"
    record = out_dir / f"made-s{seed}.json"
    settings = {"steps": steps, "time_limit": time_limit, "reference_s": ref["seconds"]}
    if reuse and record.exists() and tk.exists() and rs.exists():
        old = json.loads(record.read_text())
        if old.get("settings") == settings:
            return {"toolkit": tk, "rust": rs, "toolkit_wall_s": old["toolkit_wall_s"],
                    "rust_wall_s": old["rust_wall_s"]}
    t_tk = _run([sys.executable, "-m", "adamesh_train.expression", "adapt", "--audio", str(ref["wav"]),
                 "--track", str(ref["track"]), "--out", str(tk), "--seed", str(seed), "--steps", str(steps),
                 "--time-limit", str(time_limit), "--encoder", str(models / "speech_encoder.onnx"),
                 "--model", str(models / "expression.weights.amdb"), "--base-onnx", str(models / "expression.onnx")],
                out_dir / f"toolkit-s{seed}.log")
    t_rs = _run([str(adamesh), "--models", str(models), "--profile", "none", "profile", "create",
                 "--audio", str(ref["wav"]), "--track", str(ref["track"]), "-o", str(rs), "--seed", str(seed),
                 "--steps", str(steps), "--time-limit", str(time_limit)], out_dir / f"rust-s{seed}.log")
    record.write_text(json.dumps({"settings": settings, "toolkit_wall_s": t_tk, "rust_wall_s": t_rs}))
    return {"toolkit": tk, "rust": rs, "toolkit_wall_s": t_tk, "rust_wall_s": t_rs}


def _short(r: dict) -> dict:
    return {k: round(float(r[k]), 4) for k in KEYS if k in r and r[k] is not None}


def compare(corpus: Path, features: Path, models: Path, adamesh: Path, personas: list[str], seeds: list[int],
            work: Path, json_out: Path | None, steps: int = 60, time_limit: float = 600.0,
            reuse: bool = False) -> dict:
    torch_threads(1)
    enc = D.Encoder(models / "speech_encoder.onnx")
    bil, vow = D.phone_sets(corpus)
    mesh = Mesh()
    res = {"steps": steps, "seeds": seeds, "personas": {}}
    for p in personas:
        ref = reference_files(corpus, p, work / p)
        test = D.load_items(corpus, [r for r in D.corpus_rows(corpus, ("adapt_test",)) if r["persona"] == p],
                            enc, features)
        row = {"reference_s": ref["seconds"], "reference_utterances": ref["utterances"],
               "test_utterances": len(test),
               "pretrained": _short(all_metrics(onnx_predictions(models / "expression.onnx", test), test, bil, vow,
                                                mesh)),
               "runs": {}}
        for s in seeds:
            made = make_profiles(ref, work / p, s, adamesh, models, steps, time_limit, reuse)
            run = {"toolkit_wall_s": round(made["toolkit_wall_s"], 1), "rust_wall_s": round(made["rust_wall_s"], 1)}
            for who in ("toolkit", "rust"):
                run[who] = _short(all_metrics(onnx_predictions(f"profile:{made[who]}", test), test, bil, vow, mesh))
            row["runs"][str(s)] = run
            log(f"{p} seed {s}: toolkit {run['toolkit']} ({run['toolkit_wall_s']} s) / rust {run['rust']} "
                f"({run['rust_wall_s']} s)")
        for who in ("toolkit", "rust"):
            row[f"{who}_mean"] = {k: round(float(np.mean([row["runs"][str(s)][who][k] for s in seeds])), 4)
                                  for k in ("l1", "lve_mm")}
        row["rust_vs_toolkit_pct"] = {k: round(100 * (row["rust_mean"][k] / row["toolkit_mean"][k] - 1), 2)
                                      for k in ("l1", "lve_mm")}
        res["personas"][p] = row
        if json_out:
            json_out.write_text(json.dumps(res, indent=1))
    return res


def markdown(res: dict) -> str:
    """The model card's table: per persona the mean over seeds of both implementations and the difference."""
    out = ["| persona | ref (s) | test utts | pretrained L1 / LVE | toolkit L1 / LVE (mm) | Rust L1 / LVE (mm) | "
           "Rust vs toolkit L1 / LVE | seed spread L1 (toolkit; Rust) |", "|---|---|---|---|---|---|---|---|"]
    for p, r in res["personas"].items():
        spread = []
        for who in ("toolkit", "rust"):
            v = [r["runs"][s][who]["l1"] for s in r["runs"]]
            spread.append(f"{min(v):.4f}-{max(v):.4f}")
        d = r["rust_vs_toolkit_pct"]
        out.append(f"| {p} | {r['reference_s']:.1f} | {r['test_utterances']} | {r['pretrained']['l1']:.4f} / "
                   f"{r['pretrained']['lve_mm']:.2f} | {r['toolkit_mean']['l1']:.4f} / {r['toolkit_mean']['lve_mm']:.2f}"
                   f" | {r['rust_mean']['l1']:.4f} / {r['rust_mean']['lve_mm']:.2f} | {d['l1']:+.1f} % / "
                   f"{d['lve_mm']:+.1f} % | {spread[0]}; {spread[1]} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m adamesh_train.expression.parity", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", type=Path, default=Path("data/corpus"))
    ap.add_argument("--features", type=Path, default=Path("data/features"))
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--adamesh", type=Path, default=Path("target/release/adamesh"))
    ap.add_argument("--personas", default="ps009,ps028,ps001")
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--time-limit", type=float, default=600.0)
    ap.add_argument("--work", type=Path, default=Path("data/parity"))
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--reuse", action="store_true",
                    help="keep profiles an earlier run made with the same settings (e.g. when adding seeds)")
    ap.add_argument("--markdown", action="store_true", help="print the table for models/expression.md")
    a = ap.parse_args(argv)
    res = compare(a.corpus, a.features, a.models, a.adamesh, [p for p in a.personas.split(",") if p],
                  [int(s) for s in a.seeds.split(",") if s], a.work, a.json, a.steps, a.time_limit, a.reuse)
    if a.markdown:
        print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
