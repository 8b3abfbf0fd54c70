"""Which pose-style descriptor retrieves the right style family? A measurement, run on the shipped ONNX files.

    python -m adamesh_train.pose retrieval-study [--corpus data/corpus] [--json out.json]

The database entries are the training personas (their `train` utterances pooled, as in pose_styles.amdb);
queries are the 32 stylized personas (their `adapt` clips pooled) and the 24 unseen test personas (their first
~10 s of `test` utterances), as in `pose evaluate`. A retrieval is right when the retrieved persona's pose
archetype (8 families, chance 0.125) is the query's. Descriptors:

- `paper`:          eq. 3 on the VQ-encoder latents of the absolute pose (the shipped 1.0.0 rule).
- `centred`:        eq. 3 on the latents of the clip's pose minus its mean pose (each clip on its own). The
                    latents of an absolute pose mostly encode the head's resting orientation (a persona's bias,
                    which varies more than a family's dynamics); centring leaves the motion.
- `centred_dyn`:    per cluster [mean latent, mean |z_n - z_(n-1)|] of the centred latents (2 dz per row).
- `global_dyn`:     no clusters: [std of the latents over time, mean |z_n - z_(n-1)|] of the absolute pose.
- `global_std`, `global_delta`: the two halves of `global_dyn` alone.
- `combined`:       `global_dyn` L1 + the `paper` distance, each divided by its median over the entries.
- `cluster_delta`:  semantic-aware dynamics: per cluster the mean |z_n - z_(n-1)| (absolute pose).
- `pose_desc[:w_mean[:w_matrix]]`: rule `pose_descriptor` (database 3.0.0, style.py steps 9-10): the 15 log
                    pose-motion values of the raw pose (descriptor.py), robustly scaled over the entries, plus
                    w_mean x the mean-pose term and w_matrix x the median-scaled `paper` distance (default 0, 0).
- `pose_fam[:w_mean[:w_matrix]]`: the shipped 3.0.0 form: the family of the entry nearest by the descriptor alone,
                    then within that family the lowest `pose_desc:w_mean:w_matrix` score (shipped: pose_fam:0:1).
All distances: the eq. 3 rule (mean over common clusters of the row L1) or plain L1 for `global_dyn`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .data import ensure_features, load_items
from .onnx_vq import OnnxVQEncoder
from .descriptor import pose_descriptor, robust_scale
from .style import FAMILIES, KMEANS, assign_clusters, distance, latent_labels

VARIANTS = ("paper", "centred", "centred_dyn", "global_dyn", "global_std", "global_delta", "combined",
            "cluster_delta")


def clip_parts(vq: OnnxVQEncoder, pose, features, kmeans, centre: bool):
    w = vq.w
    n = min(features.shape[0] // 2, pose.shape[0]) // w
    p = pose[: n * w].astype(np.float32)
    if centre:
        p = p - p.mean(0, keepdims=True)
    z = vq(p)
    lab = latent_labels(assign_clusters(features[: 2 * n * w], kmeans), n, w)
    dz = np.abs(np.diff(z, axis=0, prepend=z[:1]))
    return z, lab, dz


def describe(vq, clips, kmeans, variant):
    """clips: [(pose, features)] of one person -> a descriptor (sparse matrix or dense vector)."""
    parts = [clip_parts(vq, p, f, kmeans, centre=variant in ("centred", "centred_dyn")) for p, f in clips]
    z = np.concatenate([a for a, _, _ in parts])
    lab = np.concatenate([b for _, b, _ in parts])
    dz = np.concatenate([c[1:] for _, _, c in parts if len(c) > 1])
    if variant == "global_dyn":
        return np.concatenate([z.std(0), dz.mean(0)])
    if variant == "global_std":
        return z.std(0)
    if variant == "global_delta":
        return dz.mean(0)
    if variant == "combined":
        return (describe(vq, clips, kmeans, "global_dyn"), describe(vq, clips, kmeans, "paper"))
    if variant == "cluster_delta":  # semantic-aware dynamics: per cluster mean |z_n - z_(n-1)|
        dzf = np.concatenate([c for _, _, c in parts])
        cl = np.unique(lab)
        return cl, np.stack([dzf[lab == k].astype(np.float64).mean(0) for k in cl])
    if variant == "centred_dyn":
        dzf = np.concatenate([c for _, _, c in parts])  # first row of a clip: 0 (prepend), kept for alignment
        rows = np.concatenate([z, dzf], 1)
    else:
        rows = z
    cl = np.unique(lab)
    vec = np.stack([rows[lab == k].astype(np.float64).mean(0) for k in cl])
    return cl, vec


def dist(q, e, variant):
    if variant.startswith("global"):
        return float(np.abs(q - e).sum())
    if variant == "combined":
        return (float(np.abs(q[0] - e[0]).sum()), distance(q[1][0], q[1][1], e[1][0], e[1][1]))
    return distance(q[0], q[1], e[0], e[1])


def groups_of(items):
    g = {}
    for it in sorted(items, key=lambda x: x["id"]):
        g.setdefault(it["persona"], []).append(it)
    return g


def first_seconds(items, frames=250):
    out = []
    for _, its in groups_of(items).items():
        tot = 0
        for it in its:
            if tot >= frames:
                break
            out.append(it)
            tot += it["pose"].shape[0]
    return out


def desc_weights(variant):
    parts = variant.split(":")[1:]
    return float(parts[0]) if parts else 0.0, float(parts[1]) if len(parts) > 1 else 0.0


def accuracy_desc(vq, kmeans, db_groups, query_items, variant, cache):
    """Rule `pose_descriptor` with the weights in the variant's name (pose_desc:w_mean:w_matrix)."""
    w_mean, w_matrix = desc_weights(variant)
    keys = sorted(db_groups)
    if "desc" not in cache:
        rows = [pose_descriptor([it["pose"] for it in db_groups[k]]) for k in keys]
        cache["desc"] = (np.stack([d for d, _ in rows]), np.stack([m for _, m in rows]))
    E, M = cache["desc"]
    sd, sm = robust_scale(E)[1], robust_scale(M)[1]
    if w_matrix > 0 and "paper" not in cache:
        cache["paper"] = [describe(vq, [(it["pose"], it["features"]) for it in db_groups[k]], kmeans, "paper")
                          for k in keys]
    fam_db = [db_groups[k][0]["archetype"] for k in keys]
    ok = []
    for p, its in groups_of(query_items).items():
        q, qm = pose_descriptor([it["pose"] for it in its])
        c = (np.abs(E - q) / sd).mean(1) + w_mean * (np.abs(M - qm) / sm).mean(1)
        if w_matrix > 0:
            qp = describe(vq, [(it["pose"], it["features"]) for it in its], kmeans, "paper")
            b = np.array([dist(qp, e, "paper") for e in cache["paper"]])
            c = c + w_matrix * b / np.median(b[np.isfinite(b)])
        if variant.startswith("pose_fam"):
            f = fam_db[int(np.argmin((np.abs(E - q) / sd).mean(1)))]
            cand = [i for i in range(len(keys)) if fam_db[i] == f]
            i = cand[int(np.argmin(c[cand]))]
        else:
            i = int(np.argmin(c))
        ok.append(fam_db[i] == its[0]["archetype"])
    return float(np.mean(ok)), len(ok)


def accuracy(vq, kmeans, db_groups, query_items, variant, cache=None):
    if variant.startswith(("pose_desc", "pose_fam")):
        return accuracy_desc(vq, kmeans, db_groups, query_items, variant, {} if cache is None else cache)
    keys = sorted(db_groups)
    dbd = [describe(vq, [(it["pose"], it["features"]) for it in db_groups[k]], kmeans, variant) for k in keys]
    fam_db = [db_groups[k][0]["archetype"] for k in keys]
    ok = []
    for p, its in groups_of(query_items).items():
        q = describe(vq, [(it["pose"], it["features"]) for it in its], kmeans, variant)
        d = np.array([dist(q, e, variant) for e in dbd])
        if variant == "combined":  # each distance scaled by its median over the entries, then summed
            d = d[:, 0] / np.median(d[:, 0]) + d[:, 1] / np.median(d[:, 1][np.isfinite(d[:, 1])])
        i = int(np.argmin(d))
        ok.append(fam_db[i] == its[0]["archetype"])
    return float(np.mean(ok)), len(ok)


def study(corpus, features, vq_onnx, variants, json_out=None) -> dict:
    """Family accuracy of each descriptor variant (comma list `variants`, of VARIANTS) on the adapt personas and
    on the unseen test personas' first seconds; written to `json_out` when given."""
    vq = OnnxVQEncoder(vq_onnx)
    km = np.load(KMEANS)
    ensure_features(corpus, ["train", "adapt", "test"], features)
    tr = load_items(corpus, ["train"], vq.w, features, mel_cache=None)
    ad = load_items(corpus, ["adapt"], vq.w, features, mel_cache=None)
    te = first_seconds(load_items(corpus, ["test"], vq.w, features, mel_cache=None))
    db_groups = groups_of(tr)
    res = {"entries": len(db_groups), "chance": 1 / len(FAMILIES)}
    cache = {}
    for v in variants.split(","):
        acc_a, na = accuracy(vq, km, db_groups, ad, v, cache)
        acc_t, nt = accuracy(vq, km, db_groups, te, v, cache)
        res[v] = {"family_accuracy_adapt": acc_a, "adapt_personas": na,
                  "family_accuracy_test_personas": acc_t, "test_personas": nt}
        print(f"{v}: adapt {acc_a:.3f} ({na}) test {acc_t:.3f} ({nt})", flush=True)
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res
