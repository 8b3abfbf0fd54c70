"""Speech encoder: streaming HuBERT trained here (frame phone classification), exported to the runtime's ONNX
contract.

    python -m adamesh_train.encoder train  --corpus data/corpus [--corpus data/corpus-extra] --out data/checkpoints/encoder
    python -m adamesh_train.encoder mfcc-kmeans --corpus data/corpus --out data/checkpoints/encoder/mfcc_kmeans100.npy --frames 50000
    python -m adamesh_train.encoder train  ... --mask-weight 1.0 --mfcc-kmeans data/checkpoints/encoder/mfcc_kmeans100.npy
    python -m adamesh_train.encoder export --ckpt data/checkpoints/encoder/best.pt --corpus data/corpus --out models
    python -m adamesh_train.encoder export-hubert --model facebook/hubert-base-ls960 --out models/hubert_base.onnx
    python -m adamesh_train.encoder bench  --onnx models/speech_encoder.onnx
    python -m adamesh_train.encoder split  --model models/speech_encoder.onnx
    python -m adamesh_train.encoder stream-export --model models/speech_encoder.onnx

`export` writes speech_encoder.onnx (fp32), speech_encoder.int8.onnx (MatMul int8), speech_encoder.kmeans512.npy,
the evaluation JSON and the posterior plot, and prints sha256 and sizes.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..common import torch_threads
from ..versions import SPEECH_ENCODER_VERSION
from .card import write_card
from .data import AugConfig, sample_training_frames
from .hubert_export import export_pretrained
from .mfcc import fit_units
from .model import EncoderConfig
from .onnx_io import bench_window, read_metadata
from .release import release
from .split import split
from .stream import bench as stream_bench
from .stream import export_stream, int8_report, quantize_stream, stream_report
from .train import train


def _ints(s: str) -> tuple:
    return tuple(int(v) for v in s.split(","))


def cmd_train(a) -> int:
    cfg = EncoderConfig(hidden=a.hidden, heads=a.heads, ffn=a.ffn, conv_dim=_ints(a.conv_dim),
                        pos_kernel=a.pos_kernel, left=_ints(a.left), right=_ints(a.right), dropout=a.dropout)
    print(f"encoder config: {cfg.to_json()} -> context {cfg.context} frames, lookahead {cfg.lookahead} frames")
    aug = None if not a.no_aug else AugConfig(p_speed=0, p_reverb=0, p_band=0, p_noise=0, level_db=(-20, -20))
    train([Path(c) for c in a.corpus], Path(a.out), a.steps, a.batch, a.crop, a.lr, a.seed, a.threads, cfg,
          ckpt_minutes=a.ckpt_minutes, eval_every=a.eval_every, max_minutes=a.max_minutes, aug=aug,
          reload_minutes=a.reload_minutes, mask_weight=a.mask_weight,
          units_path=Path(a.mfcc_kmeans) if a.mfcc_kmeans else None, mask_prob=a.mask_prob, mask_span=a.mask_span,
          unmasked_weight=a.unmasked_weight, phone_input=a.phone_input, clean_phone_from=a.clean_phone_from)
    return 0


def cmd_mfcc_kmeans(a) -> int:
    torch_threads(a.threads)
    t0 = time.time()
    feats, info = sample_training_frames([Path(c) for c in a.corpus], a.frames, a.seed)
    t1 = time.time()
    u = fit_units(feats, a.k, a.seed, a.iters)
    path = u.save(Path(a.out))
    counts = np.bincount(u.assign_features(feats), minlength=u.k)
    p = counts / counts.sum()
    info.update(k=u.k, mean_sq_dist=round(u.mean_sq_dist, 4), out=str(path), bytes=path.stat().st_size,
                mfcc_s=round(t1 - t0, 1), kmeans_s=round(time.time() - t1, 1),
                cluster_frames_min=int(counts.min()), cluster_frames_max=int(counts.max()),
                unit_perplexity=round(float(np.exp(-(p[p > 0] * np.log(p[p > 0])).sum())), 1))
    print(json.dumps(info))
    return 0


def cmd_export(a) -> int:
    rep = release(Path(a.ckpt), [Path(c) for c in a.corpus], Path(a.out), a.name, a.version, a.seed,
                  threads=a.threads, kmeans_frames=a.kmeans_frames, bench_repeats=a.bench_repeats)
    if a.card:
        cmd = " ".join(["python -m adamesh_train.encoder export"] + sys.argv[2:])
        write_card(Path(a.out) / f"{a.name}.eval.json", Path(a.out) / f"{a.name}.md", a.train_cmd, cmd,
                   a.card_notes)
    print(json.dumps(rep["files"], indent=1))
    return 0


def cmd_export_hubert(a) -> int:
    p = export_pretrained(a.model, Path(a.out), context=a.context, lookahead=a.lookahead, random_init=a.random_init)
    print(p)
    return 0


def cmd_split(a) -> int:
    front, ctx, rep = split(Path(a.model), Path(a.out) if a.out else None)
    print(f"{front}\n{ctx}\n{rep}")
    return 0


def cmd_stream_export(a) -> int:
    out, rep = export_stream(Path(a.model), Path(a.out) if a.out else None)
    rep.update(stream_report(out, Path(a.model), Path(a.wav_dir) if a.wav_dir else None, a.max_wavs))
    stem = Path(a.model).name[: -len(".onnx")].removesuffix(".context")
    if a.bench_repeats:
        rep["cost"] = stream_bench(out, Path(a.model).parent / f"{stem}.context.onnx", a.bench_repeats)
    if a.int8:
        q = quantize_stream(out, out.with_name(out.name.replace(".onnx", ".int8.onnx")), a.per_channel)
        front = Path(a.model).parent / f"{stem}.frontend.onnx"
        km = Path(a.model).parent / f"{stem}.kmeans512.npy"
        wavs = sorted(Path(a.wav_dir).rglob("*.wav"))[:a.max_wavs] if a.wav_dir else []
        rep["int8"] = {"file": str(q), **int8_report(out, q, front, wavs, km if km.is_file() else None)}
    print(out)
    print(json.dumps(rep, indent=1))
    return 0


def cmd_bench(a) -> int:
    meta = read_metadata(Path(a.onnx))
    ctx = a.context if a.context is not None else int(meta["context"])
    print(json.dumps(bench_window(Path(a.onnx), ctx, a.step, a.lookahead, a.repeats, a.threads)))
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m adamesh_train.encoder", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = EncoderConfig()
    t = sub.add_parser("train", help="train (or resume) the streaming HuBERT")
    t.add_argument("--corpus", action="append", required=True, help="corpus dir (repeatable)")
    t.add_argument("--out", default="data/checkpoints/encoder")
    t.add_argument("--steps", type=int, default=6000)
    t.add_argument("--batch", type=int, default=8)
    t.add_argument("--crop", type=float, default=3.0, help="crop length, seconds")
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--hidden", type=int, default=d.hidden)
    t.add_argument("--heads", type=int, default=d.heads)
    t.add_argument("--ffn", type=int, default=d.ffn)
    t.add_argument("--conv-dim", default=",".join(map(str, d.conv_dim)))
    t.add_argument("--pos-kernel", type=int, default=d.pos_kernel)
    t.add_argument("--left", default=",".join(map(str, d.left)), help="attention left context per layer")
    t.add_argument("--right", default=",".join(map(str, d.right)), help="attention lookahead per layer")
    t.add_argument("--dropout", type=float, default=d.dropout)
    t.add_argument("--ckpt-minutes", type=float, default=4.0)
    t.add_argument("--eval-every", type=int, default=250)
    t.add_argument("--max-minutes", type=float, default=0.0, help="stop (and checkpoint) after this wall time")
    t.add_argument("--no-aug", action="store_true")
    t.add_argument("--reload-minutes", type=float, default=0.0,
                   help="re-scan the corpora for new utterances (a corpus still being generated) this often")
    t.add_argument("--mask-weight", type=float, default=0.0,
                   help="lambda of HuBERT's masked prediction loss (0 = phone CE only, as before)")
    t.add_argument("--mfcc-kmeans", default=None, help="units file of `mfcc-kmeans` (needed with --mask-weight)")
    t.add_argument("--mask-prob", type=float, default=0.08, help="span start probability per frame")
    t.add_argument("--mask-span", type=int, default=10, help="span length, frames")
    t.add_argument("--unmasked-weight", type=float, default=0.0,
                   help="weight of the unit CE on unmasked frames, relative to the masked ones")
    t.add_argument("--phone-input", choices=("masked", "clean"), default="masked",
                   help="phone CE on the masked forward (one pass) or on a second, unmasked pass (2x compute)")
    t.add_argument("--clean-phone-from", type=int, default=None,
                   help="with --phone-input masked: from this step on, the phone CE uses the unmasked pass")
    t.set_defaults(func=cmd_train)
    mk = sub.add_parser("mfcc-kmeans", help="MFCC k-means units: the targets of the masked prediction objective")
    mk.add_argument("--corpus", action="append", required=True, help="corpus dir (repeatable): its training audio")
    mk.add_argument("--out", default="data/checkpoints/encoder/mfcc_kmeans100.npy")
    mk.add_argument("--frames", type=int, default=50000, help="frames sampled for the fit")
    mk.add_argument("--k", type=int, default=100)
    mk.add_argument("--iters", type=int, default=30)
    mk.add_argument("--seed", type=int, default=0)
    mk.add_argument("--threads", type=int, default=1)
    mk.set_defaults(func=cmd_mfcc_kmeans)
    e = sub.add_parser("export", help="ONNX fp32 + int8, k-means, evaluation, plot")
    e.add_argument("--ckpt", default="data/checkpoints/encoder/best.pt")
    e.add_argument("--corpus", action="append", required=True, help="corpus dir(s) for evaluation and k-means")
    e.add_argument("--out", default="models")
    e.add_argument("--name", default="speech_encoder")
    e.add_argument("--version", default=SPEECH_ENCODER_VERSION,
                   help="the model's version (default: the shipped one's)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--threads", type=int, default=1)
    e.add_argument("--kmeans-frames", type=int, default=60000)
    e.add_argument("--bench-repeats", type=int, default=300)
    e.add_argument("--card", action="store_true", help="also write <out>/<name>.md, the model card")
    e.add_argument("--train-cmd", default="python -m adamesh_train.encoder train --corpus data/corpus",
                   help="the training command, for the card")
    e.add_argument("--card-notes", default="", help="a paragraph for the card (e.g. what the data was)")
    e.set_defaults(func=cmd_export)
    h = sub.add_parser("export-hubert", help="export a real HuBERT (hub id or local dir) to the same contract")
    h.add_argument("--model", default="facebook/hubert-base-ls960")
    h.add_argument("--out", default="models/hubert_base.onnx")
    h.add_argument("--context", type=int, default=100)
    h.add_argument("--lookahead", type=int, default=4)
    h.add_argument("--random-init", action="store_true", help="random weights from the model's config (tests)")
    h.set_defaults(func=cmd_export_hubert)
    sp = sub.add_parser("split", help="frontend + context graphs for the runtime's incremental encoder")
    sp.add_argument("--model", default="models/speech_encoder.onnx")
    sp.add_argument("--out", default=None, help="folder (default: beside the model)")
    sp.set_defaults(func=cmd_split)
    se = sub.add_parser("stream-export", help="the streaming step graph (<stem>.stream.onnx) of the context part")
    se.add_argument("--model", default="models/speech_encoder.onnx",
                    help="the speech encoder (its split graphs beside it are used for the checks)")
    se.add_argument("--out", default=None, help="file (default: <stem>.stream.onnx beside the model)")
    se.add_argument("--wav-dir", default=None, help="also check on these WAVs (16 kHz mono; first --max-wavs)")
    se.add_argument("--max-wavs", type=int, default=20)
    se.add_argument("--int8", action="store_true",
                    help="also write <stem>.stream.int8.onnx (MatMul int8) and compare it with fp32 on the WAVs")
    se.add_argument("--per-channel", action="store_true", help="with --int8: per-channel weights")
    se.add_argument("--bench-repeats", type=int, default=300,
                    help="CPU ms per hop of the stream graph vs the context graph (0: not measured)")
    se.set_defaults(func=cmd_stream_export)
    b = sub.add_parser("bench", help="cost of the runtime window on N threads")
    b.add_argument("--onnx", required=True)
    b.add_argument("--context", type=int)
    b.add_argument("--step", type=int, default=2)
    b.add_argument("--lookahead", type=int, default=4)
    b.add_argument("--repeats", type=int, default=300)
    b.add_argument("--threads", type=int, default=1)
    b.set_defaults(func=cmd_bench)
    return ap


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
