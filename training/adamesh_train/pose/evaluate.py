"""Evaluation in the shape of AdaMesh Tables 1 and 3 on held-out stylized personas (adapt_test sentences, styles
retrieved from each persona's adapt clips), plus retrieval accuracy and plots.

Metrics (pose sequences, degrees, 25 fps):
- FID: Frechet distance between Gaussians fitted to features of 64-frame windows (stride 32) of ground truth and
  generated tracks; features = the 32-d penultimate layer of a small 1-D conv classifier of the pose archetype
  trained here on ground-truth train/val windows (angles and velocities normalized).
- LSD: mean over sequences and the three angles of the standard deviation over time (pose dynamics; GT given too).
- Div-psi: mean L2 distance between the features of random pairs of generated windows (Bailando-style diversity).
- bias error: mean over sequences of |mean_t(generated) - mean_t(GT)| (deg, averaged over angles): does the style
  carry the persona's resting head orientation.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..common import log, torch_threads
from .data import load_items
from .export import TEMPERATURE, TOP_K
from .gpt import generate, load_gpt
from .style import FAMILIES, KMEANS, build_db, retrieval_eval
from .vq import load_vq

WIN, STRIDE = 64, 32


class PoseFeat(nn.Module):
    def __init__(self, n_cls=8):
        super().__init__()
        self.net = nn.Sequential(nn.Conv1d(6, 64, 5, padding=2), nn.ReLU(), nn.Conv1d(64, 64, 5, stride=2, padding=2),
                                 nn.ReLU(), nn.Conv1d(64, 64, 5, stride=2, padding=2), nn.ReLU())
        self.fc = nn.Linear(64, 32)
        self.cls = nn.Linear(32, n_cls)
        self.register_buffer("scale", torch.tensor([5.0, 6.0, 4.0, 0.3, 0.3, 0.3]))

    def feats(self, pose):  # [B, T, 3]
        v = torch.diff(pose, dim=1, prepend=pose[:, :1])
        x = torch.cat([pose, v], -1) / self.scale
        return torch.tanh(self.fc(self.net(x.transpose(1, 2)).mean(-1)))

    def forward(self, pose):
        return self.cls(self.feats(pose))


def windows(track):
    return [track[s:s + WIN] for s in range(0, track.shape[0] - WIN + 1, STRIDE)]


def train_feat(items, steps=1500, seed=0):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    X, Y = [], []
    for it in items:
        for wdw in windows(it["pose"]):
            X.append(wdw)
            Y.append(FAMILIES.index(it["archetype"]))
    X, Y = torch.from_numpy(np.stack(X)), torch.tensor(Y)
    m = PoseFeat()
    opt = torch.optim.Adam(m.parameters(), 2e-3)
    for s in range(steps):
        ix = torch.from_numpy(rng.integers(0, len(X), 128))
        loss = F.cross_entropy(m(X[ix]), Y[ix])
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    with torch.no_grad():
        acc = float((m(X[:4000]).argmax(1) == Y[:4000]).float().mean())
    return m, acc


@torch.no_grad()
def feat_of(m, tracks):
    ws = [w for t in tracks for w in windows(t)]
    if not ws:
        return np.zeros((0, 32))
    return m.feats(torch.from_numpy(np.stack(ws).astype(np.float32))).numpy().astype(np.float64)


def fid(a, b):
    mu1, mu2 = a.mean(0), b.mean(0)
    s1, s2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    # sqrtm of s1 s2 through the symmetric form s1^1/2 s2 s1^1/2
    e, V = np.linalg.eigh(s1)
    r1 = (V * np.sqrt(np.clip(e, 0, None))) @ V.T
    e2 = np.linalg.eigvalsh(r1 @ s2 @ r1)
    return float(((mu1 - mu2) ** 2).sum() + np.trace(s1) + np.trace(s2) - 2 * np.sqrt(np.clip(e2, 0, None)).sum())


def div(f, rng, pairs=2000):
    if len(f) < 2:
        return float("nan")
    i, j = rng.integers(0, len(f), pairs), rng.integers(0, len(f), pairs)
    return float(np.linalg.norm(f[i] - f[j], axis=1).mean())


def lsd(tracks):
    return float(np.mean([t.std(0).mean() for t in tracks]))


def bias_err(gen, gt):
    return float(np.mean([np.abs(g.mean(0) - t.mean(0)).mean() for g, t in zip(gen, gt)]))


@torch.no_grad()
def run_condition(gpt, vq, items, style_of, temperature, top_k, seed):
    out = []
    for k, it in enumerate(items):
        emb = style_of(it)
        if gpt.cfg.variant == "regress":
            ch = generate(gpt, it["features"], it["mel"], emb, seed=seed + k)
            y = (torch.from_numpy(ch).view(-1, 3) * vq.pose_scale + vq.pose_mean).numpy()
        else:
            codes = generate(gpt, it["features"], it["mel"], emb, temperature, top_k, seed=seed + k)
            y = vq.decode(torch.from_numpy(codes)[None])[0].numpy()
        out.append(y)
    return out


def evaluate_models(corpus, features, vq_path, gpt_path, gpt_mel, gpt_regress, out, plots_dir=None, seed=0,
                    gpt_extra=None) -> dict:
    """Tables 1 / 3 from the training checkpoints (VQ, full GPT, the mel-only and regression ablations where they
    exist, `gpt_extra` as an extra row): retrieval accuracy, FID / LSD / Div / bias error on adapt_test, written to
    `out` (JSON); the figures into `plots_dir` when given."""
    torch_threads(1)
    rng = np.random.default_rng(seed)
    vq, gpt = load_vq(vq_path), load_gpt(gpt_path)
    w = vq.cfg.w
    km = np.load(KMEANS)
    tr = load_items(corpus, ["train"], w, features, log=log)
    va = load_items(corpus, ["val"], w, features)
    ad = load_items(corpus, ["adapt"], w, features)
    at = load_items(corpus, ["adapt_test"], w, features)
    te = load_items(corpus, ["test"], w, features)
    res = {"temperature": TEMPERATURE, "top_k": TOP_K}
    # retrieval
    dbs = {e: build_db(vq, gpt, tr, km, e) for e in ("persona", "sequence")}
    for e, db in dbs.items():
        acc, rows = retrieval_eval(vq, db, ad, km)
        # unseen test personas: their first ~10 s of test utterances as the reference
        ref = []
        by = {}
        for it in sorted(te, key=lambda x: x["id"]):
            by.setdefault(it["persona"], []).append(it)
        for p, its in by.items():
            tot = 0
            for it in its:
                if tot >= 250:
                    break
                ref.append(it)
                tot += it["pose"].shape[0]
        acc_t, _ = retrieval_eval(vq, db, ref, km)
        res[f"retrieval_{e}"] = {"family_accuracy_adapt": acc, "family_accuracy_test_personas": acc_t,
                                 "chance": 1 / len(FAMILIES), "entries": int(len(db["offsets"]) - 1)}
        log(f"retrieval {e}: adapt {acc:.3f} test {acc_t:.3f}")
        if e == "persona":
            retrieved = {r["persona"]: r["retrieved"] for r in rows}
    db = dbs["persona"]
    # feature model for FID / Div
    fm, facc = train_feat(tr + va)
    res["fid_feature_model_train_acc"] = facc
    log(f"feature model acc {facc:.3f}")
    emb_of = lambda model, i: model.style_embedding(torch.tensor([int(db["persona"][i])]))[0].numpy()  # noqa: E731
    n_db = len(db["offsets"]) - 1
    rand_idx = {p: int(rng.integers(n_db)) for p in sorted({it["persona"] for it in at})}
    gt = [it["pose"] for it in at]
    conds = {"ours": (gpt, lambda it: emb_of(gpt, retrieved[it["persona"]]))}
    conds["w/o style matrix (random style)"] = (gpt, lambda it: emb_of(gpt, rand_idx[it["persona"]]))
    extra = [("ours, GPT 4x256 (not shipped)", gpt_extra)] if gpt_extra else []
    for name, path in [("w/o encoder features (mel only)", gpt_mel), ("w/o VQ-VAE (regression)", gpt_regress)] + extra:
        if Path(path).exists():
            mm = load_gpt(path)
            conds[name] = (mm, (lambda mm_: (lambda it: emb_of(mm_, retrieved[it["persona"]])))(mm))
        else:
            res[name] = "not trained"
    fg = feat_of(fm, gt)
    res["ground_truth"] = {"LSD": lsd(gt), "Div": div(fg, rng), "windows": int(len(fg)), "sequences": len(gt)}
    gens = {}
    for name, (model, st) in conds.items():
        g = run_condition(model, vq, at, st, TEMPERATURE, TOP_K, seed)
        gens[name] = g
        f = feat_of(fm, g)
        res[name] = {"FID": fid(fg, f), "LSD": lsd(g), "Div": div(f, rng), "bias_error_deg": bias_err(g, gt)}
        log(f"{name}: {res[name]}")
    # VQ reconstruction on adapt_test (upper bound of the decoder)
    with torch.no_grad():
        rec = [vq.decode(vq.quantize(vq.encode(torch.from_numpy(t)[None])))[0].numpy() for t in gt]
    fr = feat_of(fm, rec)
    res["vq_reconstruction"] = {"FID": fid(fg, fr), "LSD": lsd(rec), "Div": div(fr, rng),
                                "l1_deg": float(np.mean([np.abs(r - t).mean() for r, t in zip(rec, gt)]))}
    Path(out).write_text(json.dumps(res, indent=1))
    log(json.dumps(res, indent=1))
    if plots_dir:
        plots(Path(plots_dir), at, gens, vq, db, ad, km)
    return res


def plots(out, at, gens, vq, db, ad, km):
    import matplotlib  # plotting only: the other functions run without it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    k = int(np.argmax([it["pose"].shape[0] for it in at[:40]]))
    it = at[k]
    t = np.arange(it["pose"].shape[0]) / 25
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.plot(t, it["pose"][:, 1], "k", lw=2, label="ground truth")
    for name, g in gens.items():
        ax.plot(t, g[k][:, 1], lw=1, label=name)
    ax.set_xlabel("s")
    ax.set_ylabel("yaw (deg)")
    ax.set_title(f"yaw, {it['id']} (persona {it['persona']}, {it['archetype']})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "pose_yaw_curves.png", dpi=90)
    plt.close(fig)
    # PCA (sklearn is not in the venv, so no t-SNE) of the dense style matrices (eq. 3, zeros where unobserved)
    off = db["offsets"]
    dense = []
    for i in range(len(off) - 1):
        S = np.zeros((512, db["vectors"].shape[1]))
        S[db["clusters"][off[i]:off[i + 1]]] = db["vectors"][off[i]:off[i + 1]]
        dense.append(S.ravel())
    X = np.stack(dense)
    mu = X.mean(0)
    U, s, Vt = np.linalg.svd(X - mu, full_matrices=False)
    P = (X - mu) @ Vt[:2].T
    fig, ax = plt.subplots(figsize=(6, 5))
    fam = db["family"]
    for f in range(len(FAMILIES)):
        ax.scatter(P[fam == f, 0], P[fam == f, 1], s=12, label=FAMILIES[f])
    ax.legend(fontsize=7)
    ax.set_title("style matrices of the database (PCA; t-SNE needs sklearn, absent)")
    fig.tight_layout()
    fig.savefig(out / "pose_style_pca.png", dpi=90)
    plt.close(fig)
