"""`export`: from a checkpoint to the shipped files, with every figure of the model card measured on them:
ONNX fp32 + int8 (MatMul), frame phone accuracy (held-out voices, held-out real speech, val) for torch, ONNX fp32,
ONNX int8 and the runtime's windowed inference, windowed vs full-context agreement, cost on 1 thread, the
512-cluster k-means of the features, a posterior plot."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from ..common import ort_session, sha256_file, torch_threads
from ..corpus.phones import PHONES
from .data import SIL_ID, load_corpus
from .kmeans import kmeans
from .model import HOP
from .onnx_io import bench_window, export_encoder, full, quantize_int8, read_metadata, run, windowed
from .train import load_checkpoint

KMEANS_K = 512


def _acc(pred: np.ndarray, y: np.ndarray) -> tuple[int, int, int, int]:
    sp = y != SIL_ID
    return int((pred == y).sum()), len(y), int((pred[sp] == y[sp]).sum()), int(sp.sum())


def _head(model):
    W = model.phone_head.weight.detach().numpy()
    b = model.phone_head.bias.detach().numpy()
    return lambda f: f @ W.T + b


def measure_split(utts, model, sess_fp32, sess_int8, ctx: int, la: int, step: int = 2) -> dict:
    head = _head(model)
    tot = {k: np.zeros(4, np.int64) for k in ("torch", "onnx_fp32", "onnx_int8", "windowed_fp32", "windowed_int8")}
    diffs, rel, agree, q_agree, q_rel = [], [], [], [], []
    f32 = lambda s: run(sess_fp32, s)
    i8 = lambda s: run(sess_int8, s)
    for u in utts:
        y = u.frame_labels()
        t = len(y)
        if t == 0:
            continue
        with torch.no_grad():
            ft = model(torch.from_numpy(u.audio)[None])[0].numpy()
        fo = run(sess_fp32, u.audio)
        fq = run(sess_int8, u.audio)
        fw = windowed(f32, u.audio, ctx, step, la)
        fwf = full(f32, u.audio, la, step)
        fwq = windowed(i8, u.audio, ctx, step, la)
        for k, f in (("torch", ft), ("onnx_fp32", fo), ("onnx_int8", fq), ("windowed_fp32", fw[:t]),
                     ("windowed_int8", fwq[:t])):
            tot[k] += _acc(head(f).argmax(-1), y)
        diffs.append(float(np.abs(fw - fwf).max()))
        rel.append(float(np.linalg.norm(fw - fwf) / (np.linalg.norm(fwf) + 1e-12)))
        agree.append(float((head(fw).argmax(-1) == head(fwf).argmax(-1)).mean()))
        q_rel.append(float(np.linalg.norm(fq - fo) / (np.linalg.norm(fo) + 1e-12)))
        q_agree.append(float((head(fq).argmax(-1) == head(fo).argmax(-1)).mean()))
    out = {k: {"frame_acc": round(v[0] / max(1, v[1]), 4), "frame_acc_speech": round(v[2] / max(1, v[3]), 4),
               "frames": int(v[1])} for k, v in tot.items()}
    out["utterances"] = len(utts)
    out["windowed_vs_full"] = {"max_abs_diff": max(diffs, default=0.0), "mean_rel_l2": float(np.mean(rel or [0])),
                               "argmax_agreement": float(np.mean(agree or [1]))}
    out["int8_vs_fp32"] = {"mean_rel_l2": float(np.mean(q_rel or [0])),
                           "argmax_agreement": float(np.mean(q_agree or [1]))}
    return out


def off_contract(utts, model, sess, settings) -> dict:
    """Frame accuracy when the runtime is set to a smaller window than the model was trained for
    (stream.lookahead_ms / encoder_context_frames): the latency/quality trade-off."""
    head = _head(model)
    f = lambda a: run(sess, a)
    out = {}
    for ctx, la in settings:
        c = n = 0
        for u in utts:
            y = u.frame_labels()
            if len(y):
                p = head(windowed(f, u.audio, ctx, 2, la)[:len(y)]).argmax(-1)
                c += int((p == y).sum())
                n += len(y)
        out[f"context={ctx},lookahead={la}"] = round(c / max(1, n), 4)
    return out


def plot_posteriors(model, sess, u, path: Path, title: str) -> None:
    import matplotlib  # plotting only: the other functions run without it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = run(sess, u.audio)
    z = _head(model)(f)
    p = np.exp(z - z.max(-1, keepdims=True))
    p /= p.sum(-1, keepdims=True)
    y = u.frame_labels()
    t = np.arange(len(y)) * HOP / 16000
    fig, ax = plt.subplots(2, 1, figsize=(14, 8), sharex=True, gridspec_kw={"height_ratios": [1, 4]})
    ax[0].plot(np.arange(len(u.audio)) / 16000, u.audio, lw=0.3, color="k")
    ax[0].set_ylabel("wave")
    ax[0].set_title(title)
    ax[1].imshow(p.T, aspect="auto", origin="lower", cmap="magma", extent=(0, len(y) * HOP / 16000, -0.5,
                                                                           len(PHONES) - 0.5), vmin=0, vmax=1)
    ax[1].plot(t + HOP / 32000, y, ".", color="cyan", ms=3, label="true phone (exact timing)")
    ax[1].set_yticks(range(len(PHONES)))
    ax[1].set_yticklabels(PHONES, fontsize=6)
    ax[1].set_xlabel("time (s)")
    ax[1].set_ylabel("phone posterior")
    ax[1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _gather(corpora, split: str, cap: int = 0):
    """Utterances of a split over several corpora; an id already taken from an earlier corpus is skipped (the
    small corpus' real prompts are also in the full one)."""
    seen, out = set(), []
    for c in corpora:
        for u in load_corpus(c, (split,)):
            if u.id not in seen:
                seen.add(u.id)
                out.append(u)
    if cap and len(out) > cap:
        idx = np.random.default_rng(0).choice(len(out), cap, replace=False)
        out = [out[i] for i in sorted(idx)]
    return out


def release(ckpt: Path, corpora: list[Path], out: Path, name: str, version: str, seed: int, threads: int = 1,
            kmeans_frames: int = 60000, bench_repeats: int = 300) -> dict:
    torch_threads(threads)
    out.mkdir(parents=True, exist_ok=True)
    model, st = load_checkpoint(ckpt)
    cfg = model.cfg
    t0 = time.time()
    mp = st.get("masked_prediction") or {}
    objective = ("HuBERT masked prediction of MFCC k-means units + frame phone classification"
                 if mp.get("weight", 0) > 0 else "frame phone classification")
    fp32 = export_encoder(model, out / f"{name}.onnx", version,
                          description="streaming HuBERT (HubertModel graph, banded attention), trained here on "
                                      f"{objective}; see models/speech_encoder.md",
                          attention_left=",".join(map(str, cfg.left)), attention_right=",".join(map(str, cfg.right)),
                          phones=",".join(PHONES), training_step=st["step"])
    int8 = quantize_int8(fp32, out / f"{name}.int8.onnx")
    s32, s8 = ort_session(fp32, threads), ort_session(int8, threads)
    ctx, la = cfg.context, cfg.lookahead
    rep = {"checkpoint": str(ckpt), "step": st["step"], "seen_hours": st["seen_s"] / 3600,
           "train_compute_min": st.get("train_s", 0) / 60, "config": cfg.to_json(), "context": ctx, "lookahead": la,
           "params": sum(p.numel() for n, p in model.named_parameters() if not n.startswith("phone_head")),
           "corpora": [str(c) for c in corpora], "metadata": read_metadata(fp32),
           "masked_prediction": mp, "train_wall_min": st.get("wall_s", 0) / 60}
    splits = {}
    for sp, cap in (("test_voices", 0), ("test_real", 0), ("real_asr", 60), ("val", 60)):
        utts = _gather(corpora, sp, cap)
        if utts:
            splits[sp] = measure_split(utts, model, s32, s8, ctx, la)
            print(f"{sp}: {json.dumps(splits[sp])}", flush=True)
    rep["splits"] = splits
    tv = _gather(corpora, "test_voices", 30)
    if tv:
        rep["off_contract_test_voices_30utts"] = off_contract(
            tv, model, s32, [(ctx, la), (ctx, 2), (ctx, 0), (12, la), (5, la)])
        print(f"off-contract: {json.dumps(rep['off_contract_test_voices_30utts'])}", flush=True)
    # window cost, 1 thread (the runtime's default: step 2 frames = 40 ms, lookahead 4 frames)
    rep["cost"] = {"fp32": bench_window(fp32, ctx, 2, 4, bench_repeats, 1),
                   "int8": bench_window(int8, ctx, 2, 4, bench_repeats, 1)}
    rep["cost_by_context"] = {str(c): {"fp32": bench_window(fp32, c, 2, 4, bench_repeats // 2, 1),
                                       "int8": bench_window(int8, c, 2, 4, bench_repeats // 2, 1)}
                              for c in (12, 50)}
    print(f"cost: {json.dumps(rep['cost'])}", flush=True)
    # k-means over encoder features of the training audio (fp32 ONNX, full utterances = streamed features)
    train_u = _gather(corpora, "train", 1500)
    feats = np.concatenate([run(s32, u.audio) for u in train_u if len(u.audio) >= 400], 0)
    rng = np.random.default_rng(seed)
    if len(feats) > kmeans_frames:
        feats = feats[rng.choice(len(feats), kmeans_frames, replace=False)]
    k = min(KMEANS_K, len(feats))
    C, inertia = kmeans(feats, k, seed=seed)
    km = out / f"{name}.kmeans{KMEANS_K}.npy"
    np.save(km, C)
    rep["kmeans"] = {"k": int(k), "frames": int(len(feats)), "mean_sq_dist": inertia, "dtype": "float32",
                     "shape": list(C.shape)}
    # posterior plot on a held-out-voice utterance (and one real one)
    plots = []
    for sp, tag in (("test_voices", "heldout_voice"), ("test_real", "heldout_real")):
        utts = _gather(corpora, sp)
        if utts:
            u = sorted(utts, key=lambda u: -len(u.audio))[len(utts) // 3]
            p = out / f"{name}_posteriors_{tag}.png"
            plot_posteriors(model, s32, u, p, f"{name} phone posteriors, {sp}: {u.id} ({u.voice})")
            plots.append(p)
    rep["export_s"] = time.time() - t0
    files = [fp32, int8, km] + plots
    rep["files"] = {p.name: {"bytes": p.stat().st_size, "sha256": sha256_file(p)} for p in files}
    (out / f"{name}.eval.json").write_text(json.dumps(rep, indent=1) + "\n")
    return rep
