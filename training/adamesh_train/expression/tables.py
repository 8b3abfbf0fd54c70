"""Evaluation in the shape of the paper's Tables 1-2 and Fig. 4a/4b, plus lip sync on real speech.

    python -m adamesh_train.expression.tables table --model best.pt --encoder models/speech_encoder.onnx \
        --personas ps009,ps028,ps001 [--ablation nostyle=ck.pt,noid=ck.pt,short=ck.pt] --json out.json
    python -m adamesh_train.expression.tables curve --model best.pt ... --persona ps009 --seconds 2.5,5,10,20
    python -m adamesh_train.expression.tables ranks --model best.pt ... --persona ps009 --combos "4;8;16;32;4,8;4,8,16;4,8,16,32"
    python -m adamesh_train.expression.tables real --model best.pt ... [--profile p.profile]
    python -m adamesh_train.expression.tables plot --curve curve.json --ranks ranks.json --out-dir models

Metrics (held-out `adapt_test` sentences of stylized personas, ground-truth tracks):
- LVE: mean over frames of the maximum lip-vertex distance (mm) between the avatar meshes (assets/avatar/head.amav,
  the viewer's head) of the predicted and the true weights (FaceFormer's definition); EVE: the same on the eyelid
  region ("eyes").
- Div-delta: mean over 2000 fixed random pairs of frames (of all test frames of one condition) of the RMS vertex
  distance (mm, all 3,759 moving vertices) between the two frames' meshes: how much the face moves around
  (Bailando-style diversity; the paper gives no formula). The ground truth's value is given for reference.
- closure p/b/m: fraction of p/b/m frames (corpus phone timings) with a predicted lip gap (jawOpen - mouthClose)
  < 0.05 (truth: 0); false closure: the same on vowel frames (truth rate given); vowel jaw ratio: mean predicted /
  true jawOpen on vowel frames.
- offset: the lag (ms, + = motion late) that maximises the correlation of the predicted with the true lip gap,
  pooled over the test sentences (parabolic peak on a 40 ms grid, lags -160..+160 ms).
Real speech (`real` split of data/corpus, recorded Allison, pocketsphinx alignments, never used for training the
expression model): no face truth; closure on p/b/m, false closure and jawOpen on vowels from the alignment, the vowel
jaw ratio and the offset against the corpus' procedural track made from the same alignment (persona pn*).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..arkit import INDEX
from ..avatar import load_avatar
from ..common import log, ort_session, torch_threads
from ..encoder.data import encoder_split
from . import data as D
from . import molora
from .evaluate import CLOSURE_GAP, predict
from .personalize import apply_profile
from .profile import read_profile
from .train import adapt, load_checkpoint

JAW, CLOSE = INDEX["jawOpen"], INDEX["mouthClose"]
ROOT = Path(__file__).resolve().parents[3]


@dataclass
class AdaptSettings:
    """The adaptation of every adapted row: fixed steps (not a time budget) for a fair comparison."""
    steps: int = 80
    time_limit: float = 120.0
    rank: int = 8
    lip_weight: float = 1.0
    bilabial_weight: float = 20.0
    lr: float | None = None
    adapt_audio: bool = False  # low-rank branches on the speech path too (v1.0.0 behaviour)
    seed: int = 0


class Mesh:
    def __init__(self, path=ROOT / "assets/avatar/head.amav"):
        av = load_avatar(path)
        self.lips = av.basis(av.regions["lips"])
        self.eyes = av.basis(av.regions["eyes"])
        self.face = av.basis(np.unique(av.delta_vertex))

    @staticmethod
    def region_max(diff, basis):
        d = np.einsum("ns,svc->nvc", diff.astype(np.float32), basis)
        return np.linalg.norm(d, axis=2).max(axis=1)

    def lve(self, pred, gt):
        return float(self.region_max(pred - gt, self.lips).mean())

    def eve(self, pred, gt):
        return float(self.region_max(pred - gt, self.eyes).mean())

    def div(self, w, pairs=2000, seed=0):
        rng = np.random.default_rng(seed)
        a, b = rng.integers(0, len(w), pairs), rng.integers(0, len(w), pairs)
        d = np.einsum("ns,svc->nvc", (w[a] - w[b]).astype(np.float32), self.face)
        return float(np.sqrt((d ** 2).sum(2).mean(1)).mean())


def lip_gap(y):
    return y[:, JAW] - y[:, CLOSE]


def offset_ms(preds, refs, max_lag=4):
    """Lag (ms) of the best pooled correlation between predicted and reference lip gaps (+ = prediction late)."""
    lags = list(range(-max_lag, max_lag + 1))
    cs = []
    for L in lags:
        xs, ys = [], []
        for p, r in zip(preds, refs):
            gp, gr = lip_gap(p), lip_gap(r)
            n = len(gr)
            if L >= 0:
                xs.append(gp[L:n]); ys.append(gr[: n - L])
            else:
                xs.append(gp[: n + L]); ys.append(gr[-L:n])
        x, y = np.concatenate(xs), np.concatenate(ys)
        cs.append(float(np.corrcoef(x, y)[0, 1]))
    k = int(np.argmax(cs))
    frac = 0.0
    if 0 < k < len(cs) - 1:
        c0, c1, c2 = cs[k - 1], cs[k], cs[k + 1]
        den = c0 - 2 * c1 + c2
        frac = 0.5 * (c0 - c2) / den if den != 0 else 0.0
    return 40.0 * (lags[k] + frac), cs[k]


def lip_metrics(preds, items, bil, vow, truth=True):
    gaps, vg, vgt, jp, jg = [], [], [], [], []
    for y, it in zip(preds, items):
        fp, t = it["frame_phone"], it["expression"]
        g = np.maximum(lip_gap(y), 0.0)
        gaps.append(g[bil[fp]])
        v = vow[fp]
        vg.append(g[v]); vgt.append(np.maximum(lip_gap(t), 0.0)[v])
        jp.append(y[v, JAW]); jg.append(t[v, JAW])
    gaps, vg, vgt, jp, jg = map(np.concatenate, (gaps, vg, vgt, jp, jg))
    off, corr = offset_ms(preds, [it["expression"] for it in items])
    return {"closure_rate": float((gaps < CLOSURE_GAP).mean()), "pbm_gap": float(gaps.mean()),
            "pbm_frames": int(gaps.size), "false_closure_vowels": float((vg < CLOSURE_GAP).mean()),
            "false_closure_vowels_truth": float((vgt < CLOSURE_GAP).mean()),
            "vowel_jaw_pred": float(jp.mean()), "vowel_jaw_ref": float(jg.mean()),
            "vowel_jaw_ratio": float(jp.mean() / max(jg.mean(), 1e-6)), "vowel_frames": int(jp.size),
            "offset_ms": off, "offset_corr": corr, "utterances": len(items)}


def all_metrics(preds, items, bil, vow, mesh: Mesh):
    y, t = np.concatenate(preds), np.concatenate([it["expression"] for it in items])
    out = {"l1": float(np.abs(y - t).mean()), "l2": float(((y - t) ** 2).mean()), "lve_mm": mesh.lve(y, t),
           "eve_mm": mesh.eve(y, t), "div_delta_mm": mesh.div(y), "div_delta_gt_mm": mesh.div(t)}
    out.update(lip_metrics(preds, items, bil, vow))
    return out


@torch.no_grad()
def predictions(model, items, reference=None):
    model.eval()
    if reference is None:
        i, s = model.identity_ref[None], model.style_ref[None]
    else:
        r = torch.from_numpy(np.ascontiguousarray(reference, np.float32))[None]
        i, s = model.encode_reference(r, r)
    return [predict(model, it["features"], i, s) for it in items]


def persona_data(corpus, enc, features, persona):
    rows = D.corpus_rows(corpus)
    ad = D.load_items(corpus, [r for r in rows if r["persona"] == persona and r["split"] == "adapt"], enc, features)
    te = D.load_items(corpus, [r for r in rows if r["persona"] == persona and r["split"] == "adapt_test"], enc,
                      features)
    return ad, te


def adapted_metrics(ckpt, clips, test, bil, vow, mesh, st: AdaptSettings, mode="molora",
                    ranks=molora.DEFAULT_RANKS):
    m, _ = load_checkpoint(ckpt)
    m, ref, rep = adapt(m, clips, mode=mode, ranks=ranks, rank=st.rank, steps=st.steps, time_limit_s=st.time_limit,
                        seed=st.seed, log=lambda *_: None, lip_weight=st.lip_weight,
                        bilabial_weight=st.bilabial_weight, lr=st.lr,
                        skip=molora.frozen_prefixes(mode, st.adapt_audio))
    if mode != "full":
        molora.merge_all(m)
    r = all_metrics(predictions(m, test, ref), test, bil, vow, mesh)
    r["adaptation"] = rep
    return r


def _setup(encoder, corpus):
    torch_threads(1)
    enc = D.Encoder(encoder)
    bil, vow = D.phone_sets(corpus)
    return enc, bil, vow, Mesh()


def _short(r):
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()
            if k in ("l1", "lve_mm", "eve_mm", "div_delta_mm", "closure_rate", "vowel_jaw_ratio", "offset_ms")}


def table(model, encoder, corpus, features, personas: list[str], modes: list[str], ablation: dict[str, str],
          st: AdaptSettings, json_out) -> dict:
    """Tables 1-2: per persona the pre-trained model (neutral / with the reference) and each adaptation mode, plus
    the ablation checkpoints (`ablation`: name -> checkpoint) pre-trained and MoLoRA-adapted; JSON to `json_out`
    after every persona."""
    enc, bil, vow, mesh = _setup(encoder, corpus)
    res = {"model": str(model), "steps": st.steps, "time_limit": st.time_limit, "personas": {}}
    for p in personas:
        ad, te = persona_data(corpus, enc, features, p)
        clips = [(it["features"], it["expression"]) for it in ad]
        ref = np.concatenate([c[1] for c in clips])
        base, _ = load_checkpoint(model)
        r = {"reference_s": len(ref) / 25, "test_utterances": len(te)}
        r["pretrained_neutral"] = all_metrics(predictions(base, te), te, bil, vow, mesh)
        r["pretrained_reference"] = all_metrics(predictions(base, te, ref), te, bil, vow, mesh)
        log(f"{p} pretrained: {_short(r['pretrained_neutral'])} / ref {_short(r['pretrained_reference'])}")
        for mode in modes:
            r[mode] = adapted_metrics(model, clips, te, bil, vow, mesh, st, mode=mode)
            log(f"{p} {mode}: {_short(r[mode])} steps {r[mode]['adaptation']['steps']}")
        for name, ck in ablation.items():
            bm, _ = load_checkpoint(ck)
            r[f"{name}_pretrained_reference"] = all_metrics(predictions(bm, te, ref), te, bil, vow, mesh)
            r[f"{name}_molora"] = adapted_metrics(ck, clips, te, bil, vow, mesh, st)
            log(f"{p} {name}: {_short(r[f'{name}_molora'])}")
        res["personas"][p] = r
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def curve(model, encoder, corpus, features, persona: str, secs: list[float], st: AdaptSettings, json_out) -> dict:
    """Fig. 4a: MoLoRA metrics against the seconds of adaptation data; JSON to `json_out` after every point."""
    enc, bil, vow, mesh = _setup(encoder, corpus)
    ad, te = persona_data(corpus, enc, features, persona)
    pool = [(it["features"], it["expression"]) for it in ad]
    # more than the adapt split holds: borrow the first adapt_test sentences, evaluate on the rest (for all points)
    need, k = max(secs) * 25, 0
    while sum(len(c[1]) for c in pool) < need and k < len(te) - 3:
        pool.append((te[k]["features"], te[k]["expression"])); k += 1
    test = te[k:]
    res = {"persona": persona, "pool_s": sum(len(c[1]) for c in pool) / 25, "borrowed_test_sentences": k,
           "test_utterances": len(test), "steps": st.steps, "points": []}
    for s in secs:
        clips = D.first_seconds(pool, s)
        r = adapted_metrics(model, clips, test, bil, vow, mesh, st)
        r["seconds"] = sum(len(c[1]) for c in clips) / 25
        res["points"].append(r)
        log(f"curve {s} s: {_short(r)}")
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def rank_combinations(model, encoder, corpus, features, personas: list[str], combos: list[tuple[int, ...]],
                      st: AdaptSettings, json_out) -> dict:
    """Fig. 4b: MoLoRA metrics (mean over `personas`) per rank combination; JSON to `json_out` after each."""
    enc, bil, vow, mesh = _setup(encoder, corpus)
    res = {"steps": st.steps, "personas": ",".join(personas), "points": []}
    data = {p: persona_data(corpus, enc, features, p) for p in personas}
    for ranks in combos:
        per = []
        for p, (ad, te) in data.items():
            clips = [(it["features"], it["expression"]) for it in ad]
            per.append(adapted_metrics(model, clips, te, bil, vow, mesh, st, mode="molora", ranks=ranks))
        r = {k: float(np.mean([x[k] for x in per])) for k in per[0] if isinstance(per[0][k], (int, float))}
        r["ranks"] = list(ranks)
        r["trainable_parameters"] = per[0]["adaptation"]["trainable_parameters"]
        r["seconds_per_step"] = float(np.mean([x["adaptation"]["seconds"] / x["adaptation"]["steps"] for x in per]))
        res["points"].append(r)
        log(f"ranks {ranks}: {_short(r)} params {r['trainable_parameters']}")
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def onnx_predictions(path, items):
    """Predictions of an exported expression ONNX (whole utterance in one call, zero identity / style = the
    neutral zero point, as the runtime without a profile). Equal to the checkpoint's (export check < 1e-6).
    `profile:FILE` instead runs a profile the way the runtime does: its embedded merged model with its
    identity / style vectors."""
    path = str(path)
    vectors = None
    if path.startswith("profile:"):
        t, _ = read_profile(path[len("profile:"):])
        sess = ort_session(t["expression_model"].tobytes())
        vectors = (t["identity"].reshape(1, -1).astype(np.float32), t["style"].reshape(1, -1).astype(np.float32))
    else:
        sess = ort_session(path)
    dims = {i.name: i.shape for i in sess.get_inputs()}
    zi = np.zeros((1, dims["identity"][1]), np.float32)
    zs = np.zeros((1, dims["style"][1]), np.float32)
    if vectors is not None:
        zi, zs = vectors
    out = []
    for it in items:
        y = sess.run(None, {"features": it["features"][None].astype(np.float32), "identity": zi, "style": zs})[0][0]
        out.append(y[: len(it["expression"])])
    return out


def real_by_source(models: list[str], encoder, corpus, features, json_out) -> dict:
    """Lip metrics per transcript reliability of the recorded prompts (encoder/data.py encoder_split):
    `test_real` (reliable transcript, held out of every training), `train` (reliable, used by the encoder and by
    `pretrain --real-train`), `real_asr` (plain ASR transcript: the alignment labels are often wrong).
    `models`: checkpoints, exported .onnx files or `profile:FILE`."""
    enc, bil, vow, _ = _setup(encoder, corpus)
    rows = D.corpus_rows(corpus, ("real",))
    res = {}
    for group in ("test_real", "train", "real_asr"):
        items = D.load_items(corpus, [r for r in rows if encoder_split(r) == group], enc, features)
        res[group] = {"utterances": len(items)}
        for ck in models:
            if ck.endswith(".onnx") or ck.startswith("profile:"):
                preds = onnx_predictions(ck, items)
            else:
                m, _ = load_checkpoint(ck)
                preds = predictions(m, items)
            r = lip_metrics(preds, items, bil, vow)
            res[group][ck] = r
            log(f"real {group} {ck}: {_short(r)} pbm frames {r['pbm_frames']} "
                f"false closure vowels {r['false_closure_vowels']:.3f}")
    Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def real(models: list[str], encoder, corpus, features, json_out, profile=None, heldout=False) -> dict:
    """Lip sync on the recorded `real` split (all prompts, or with `heldout` only the encoder's test_real ones) of
    each of `models` (checkpoints, .onnx files or `profile:FILE`), and of `profile` applied to the last checkpoint."""
    enc, bil, vow, _ = _setup(encoder, corpus)
    rows = D.corpus_rows(corpus, ("real",))
    if heldout:
        rows = [r for r in rows if encoder_split(r) == "test_real"]
    items = D.load_items(corpus, rows, enc, features)
    res = {"utterances": len(items), "seconds": sum(len(it["expression"]) for it in items) / 25,
           "subset": "encoder test_real (held out of every training)" if heldout else "all real"}
    for ck in models:
        if ck.endswith(".onnx") or ck.startswith("profile:"):
            r = lip_metrics(onnx_predictions(ck, items), items, bil, vow)
            r["model_step"] = None
        else:
            m, obj = load_checkpoint(ck)
            r = lip_metrics(predictions(m, items), items, bil, vow)
            r["model_step"] = obj["step"]
        res[ck] = r
        log(f"real {ck}: {_short(r)}")
    if profile:
        m, _ = load_checkpoint(models[-1])
        i, s, _, _ = apply_profile(m, profile)
        preds = [predict(m, it["features"], i, s) for it in items]
        res["profile"] = dict(lip_metrics(preds, items, bil, vow), file=str(profile))
        log(f"real profile: {_short(res['profile'])}")
    Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def plot(curve_json=None, ranks_json=None, out_dir="models") -> None:
    """Fig. 4a (from `curve`'s JSON) and Fig. 4b (from `rank_combinations`' JSON) as PNG files in `out_dir`."""
    import matplotlib  # plotting only: not needed by the other commands

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    if curve_json:
        c = json.loads(Path(curve_json).read_text())
        pts = c["points"]
        x = [p["seconds"] for p in pts]
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        ax.plot(x, [p["lve_mm"] for p in pts], "o-", label="LVE (mm)")
        ax.plot(x, [p["eve_mm"] for p in pts], "s-", label="EVE (mm)")
        ax.set_xlabel("adaptation data (s)"); ax.set_ylabel("vertex error (mm)")
        ax2 = ax.twinx()
        ax2.plot(x, [p["div_delta_mm"] for p in pts], "^--", color="tab:green", label="Div-delta (mm)")
        ax2.axhline(pts[0]["div_delta_gt_mm"], color="tab:green", ls=":", lw=1)
        ax2.set_ylabel("Div-delta (mm; dotted: truth)")
        h1, l1 = ax.get_legend_handles_labels(); h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="best", fontsize=8)
        ax.set_title(f"MoLoRA vs adaptation data ({c['persona']}, {c['test_utterances']} test sentences)", fontsize=9)
        fig.tight_layout(); fig.savefig(out / "expression_fig4a_adaptation_data.png", dpi=110)
    if ranks_json:
        r = json.loads(Path(ranks_json).read_text())
        pts = r["points"]
        fig, ax = plt.subplots(figsize=(5.5, 3.8))
        x = [p["trainable_parameters"] for p in pts]
        ax.plot(x, [p["lve_mm"] for p in pts], "o", label="LVE (mm)")
        ax.plot(x, [p["eve_mm"] for p in pts], "s", label="EVE (mm)")
        for p, xx in zip(pts, x):
            ax.annotate(",".join(map(str, p["ranks"])), (xx, p["lve_mm"]), fontsize=7, xytext=(2, 3),
                        textcoords="offset points")
        ax.set_xscale("log"); ax.set_xlabel("trainable parameters"); ax.set_ylabel("vertex error (mm)")
        ax2 = ax.twinx()
        ax2.plot(x, [p["div_delta_mm"] for p in pts], "^", color="tab:green", label="Div-delta (mm)")
        ax2.set_ylabel("Div-delta (mm)")
        h1, l1 = ax.get_legend_handles_labels(); h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="best", fontsize=8)
        ax.set_title(f"rank combinations ({r['personas']})", fontsize=9)
        fig.tight_layout(); fig.savefig(out / "expression_fig4b_ranks.png", dpi=110)



if __name__ == "__main__":  # python -m adamesh_train.expression.tables = python -m adamesh_train.expression tables
    from .__main__ import run_tables

    run_tables()
