"""Semantic-aware pose style matrix (AdaMesh eq. 3), the style database and L1 retrieval.

Exact definition (a Rust re-implementation follows this text):

1. Inputs: a reference clip = 16 kHz audio and its 25 fps head pose track (pitch, yaw, roll degrees).
   Encoder features F [Fe, 256] (models/speech_encoder.onnx, 50 Hz, whole clip at once), pose P [T, 3].
   N = min(Fe // 2, T) // w codes (w = frames_per_code); use P[: N w] and F[: 2 N w].
2. Cluster label of encoder frame t: c_t = argmin_k sum_d (F[t, d] - K[k, d])^2 over the 512 rows of
   models/speech_encoder.kmeans512.npy (lowest k on ties).
3. Latents: Z = pose_vq_encoder(P[: N w]) [N, dz] (the continuous encoder output, before quantization), one per code.
   Latent n covers pose frames [n w, (n + 1) w) = encoder frames [2 n w, 2 (n + 1) w); its label L_n is the MODE of
   c_t over those 2w frames (the most frequent cluster; ties -> the lowest cluster id).
4. Style matrix: S[k] = mean of Z[n] over n with L_n = k, for the observed clusters only
   (clusters = sorted ascending ids with at least one latent, vectors = the means, counts = the numbers of latents).
   For several clips of one person (database entries are per neutral persona, below) the (Z, L) pairs of all clips
   (each clip encoded on its own) are pooled before averaging.
5. Distance between a query Q and a database entry E (both sparse over clusters):
       common = clusters observed in both.
       if |common| >= 1: d(Q, E) = (1 / |common|) sum_{k in common} sum_{j < dz} |Q[k, j] - E[k, j]|
       (mean over the common clusters of the row L1 distance; clusters observed in only one of the two are ignored);
       otherwise d(Q, E) = +inf.
   Retrieved index = argmin_i d(Q, E_i) (lowest i on ties). If every distance is +inf (no common cluster with any
   entry), fallback: argmin_i sum_j |mean_Q[j] - mean_Ei[j]|, mean_X = the count-weighted mean of X's vectors
   (= the mean of all its latents).
6. The retrieved entry's `embeddings` row is fed to pose_gpt_step.onnx's `style` input.

Database file (models/pose_styles.amdb, the project's container format, expression/profile.py):
    offsets i64 [N + 1], clusters i64 [M], vectors f32 [M, dz], counts i64 [M], embeddings f32 [N, E],
    family i64 [N] (pose archetype index into meta.families), persona i64 [N] (GPT style index);
    entry i = rows offsets[i] .. offsets[i + 1] (clusters ascending).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..expression.profile import read_profile, write_profile
from .common import log

N_CLUSTERS = 512
KMEANS = "models/speech_encoder.kmeans512.npy"
RULE = ("common-cluster mean row-L1 (mean over clusters observed in both of sum_j |q-e|); no common cluster -> inf; "
        "all inf -> L1 of count-weighted mean latents; ties -> lowest index")
FAMILIES = ("calm", "lively", "nodder", "shaker", "tilter", "swayer", "stiff", "emphatic")


def assign_clusters(features: np.ndarray, kmeans: np.ndarray) -> np.ndarray:
    """[F, D] -> [F] int64 argmin squared Euclidean (float64, lowest index on ties)."""
    x = np.asarray(features, np.float64)
    c = np.asarray(kmeans, np.float64)
    d = (x * x).sum(1, keepdims=True) - 2.0 * x @ c.T + (c * c).sum(1)[None]
    return d.argmin(1).astype(np.int64)


def latent_labels(clusters: np.ndarray, n_codes: int, w: int) -> np.ndarray:
    """Mode of the frame clusters over each code's 2w encoder frames (ties -> lowest id)."""
    out = np.empty(n_codes, np.int64)
    for n in range(n_codes):
        seg = clusters[2 * w * n: 2 * w * (n + 1)]
        cnt = np.bincount(seg, minlength=N_CLUSTERS)
        out[n] = int(np.argmax(cnt))
    return out


@torch.no_grad()
def clip_latents(vq, pose: np.ndarray, features: np.ndarray, kmeans: np.ndarray):
    """One clip -> (latents [N, dz], labels [N])."""
    w = vq.cfg.w
    N = min(features.shape[0] // 2, pose.shape[0]) // w
    z = vq.encode(torch.from_numpy(np.ascontiguousarray(pose[: N * w], np.float32))[None])[0].numpy()
    lab = latent_labels(assign_clusters(features[: 2 * N * w], kmeans), N, w)
    return z.astype(np.float32), lab


def style_matrix(latents: np.ndarray, labels: np.ndarray):
    """-> clusters [M] ascending, vectors [M, dz] (per-cluster means), counts [M]."""
    cl = np.unique(labels)
    vec = np.stack([latents[labels == k].astype(np.float64).mean(0) for k in cl]).astype(np.float32)
    cnt = np.array([(labels == k).sum() for k in cl], np.int64)
    return cl.astype(np.int64), vec, cnt


def distance(qc, qv, ec, ev) -> float:
    common, qi, ei = np.intersect1d(qc, ec, assume_unique=True, return_indices=True)
    if len(common) == 0:
        return float("inf")
    return float(np.abs(qv[qi].astype(np.float64) - ev[ei]).sum(1).mean())


def retrieve(db: dict, qc, qv, qn) -> tuple[int, np.ndarray]:
    off = db["offsets"]
    n = len(off) - 1
    d = np.array([distance(qc, qv, db["clusters"][off[i]:off[i + 1]], db["vectors"][off[i]:off[i + 1]])
                  for i in range(n)])
    if np.isfinite(d).any():
        return int(np.argmin(d)), d
    qm = (qv.astype(np.float64) * qn[:, None]).sum(0) / qn.sum()
    fb = []
    for i in range(n):
        v, c = db["vectors"][off[i]:off[i + 1]].astype(np.float64), db["counts"][off[i]:off[i + 1]]
        fb.append(np.abs(qm - (v * c[:, None]).sum(0) / c.sum()).sum())
    return int(np.argmin(fb)), d


def query_from_clips(vq, clips, kmeans):
    """clips: list of (pose, features) -> (clusters, vectors, counts) pooled over the clips."""
    zs, ls = zip(*[clip_latents(vq, p, f, kmeans) for p, f in clips])
    return style_matrix(np.concatenate(zs), np.concatenate(ls))


def build_db(vq, gpt, items, kmeans, entries="persona"):
    """Database entries per neutral persona (pooled over its training utterances) or per training sequence."""
    personas = list(gpt.personas)
    groups = {}
    for it in items:
        key = it["persona"] if entries == "persona" else it["id"]
        groups.setdefault(key, []).append(it)
    offsets, cls, vecs, cnts, pidx, fam = [0], [], [], [], [], []
    for key in sorted(groups):
        its = sorted(groups[key], key=lambda x: x["id"])
        if its[0]["persona"] not in personas:  # only in smoke tests with a partial GPT
            continue
        c, v, n = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], kmeans)
        cls.append(c)
        vecs.append(v)
        cnts.append(n)
        offsets.append(offsets[-1] + len(c))
        pidx.append(personas.index(its[0]["persona"]))
        a = its[0]["archetype"]
        fam.append(FAMILIES.index(a) if a in FAMILIES else -1)
    with torch.no_grad():
        emb = gpt.style_embedding(torch.tensor(pidx)).numpy().astype(np.float32)
    return {"offsets": np.array(offsets, np.int64), "clusters": np.concatenate(cls), "vectors": np.concatenate(vecs),
            "counts": np.concatenate(cnts), "embeddings": emb, "family": np.array(fam, np.int64),
            "persona": np.array(pidx, np.int64)}


def db_meta(vq, gpt, entries, encoder_sha, vq_sha, gpt_sha=None, extra=None):
    m = {"role": "pose_styles", "version": "1.0.0", "dz": vq.cfg.dz, "n_clusters": N_CLUSTERS,
         "frames_per_code": vq.cfg.w, "retrieval_rule": RULE, "latent_label": "mode of the 2w encoder-frame clusters "
         "(ties lowest id)", "entries": entries, "families": ",".join(FAMILIES), "encoder_sha256": encoder_sha,
         "vq_sha256": vq_sha, "style_dim": int(gpt.cfg.style_dim), "kmeans": "speech_encoder.kmeans512.npy",
         "personas": ",".join(gpt.personas)}
    if gpt_sha:
        m["gpt_sha256"] = gpt_sha
    m.update(extra or {})
    return m


def write_db(path, db, meta):
    write_profile(path, db, meta)


def read_db(path):
    return read_profile(path)


def retrieval_eval(vq, db, items, kmeans, by="persona"):
    """Per reference persona (all its clips of `items` pooled): retrieved entry and whether its family matches."""
    groups = {}
    for it in items:
        groups.setdefault(it["persona"], []).append(it)
    res = []
    for p, its in sorted(groups.items()):
        q = query_from_clips(vq, [(it["pose"], it["features"]) for it in sorted(its, key=lambda x: x["id"])], kmeans)
        i, d = retrieve(db, *q)
        fam = FAMILIES.index(its[0]["archetype"]) if its[0]["archetype"] in FAMILIES else -1
        res.append({"persona": p, "family": fam, "retrieved": i, "retrieved_family": int(db["family"][i]),
                    "ok": bool(int(db["family"][i]) == fam), "clusters": int(len(q[0]))})
    acc = float(np.mean([r["ok"] for r in res])) if res else float("nan")
    return acc, res


def build_db_cli(a):
    from .data import load_items
    from .export import ENCODER_SHA, file_sha256
    from .gpt import load_gpt
    from .vq import load_vq
    vq, gpt = load_vq(a.vq), load_gpt(a.gpt)
    km = np.load(KMEANS)
    tr = load_items(a.corpus, ["train"], vq.cfg.w, a.features, log=log)
    db = build_db(vq, gpt, tr, km, a.entries)
    meta = db_meta(vq, gpt, a.entries, ENCODER_SHA, file_sha256(a.vq), file_sha256(a.gpt))
    for n in ("pose_vq_encoder.onnx", "pose_gpt_step.onnx"):  # the shipped files next to the database
        q = Path(a.out).parent / n
        if q.exists():
            meta[n.replace(".onnx", "_onnx_sha256")] = file_sha256(q)
    ad = load_items(a.corpus, ["adapt"], vq.cfg.w, a.features)
    acc, _ = retrieval_eval(vq, db, ad, km)
    meta["retrieval_family_accuracy_adapt"] = acc
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    write_db(a.out, db, meta)
    log(f"{a.out}: {len(db['offsets']) - 1} entries, {len(db['clusters'])} rows, family accuracy on adapt {acc:.3f}")
