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

Database 1.1.0 adds the rule `matrix+dynamics` (meta `retrieval`), measured to find the right style family far more
often (models/pose.md; `python -m adamesh_train.pose retrieval-study`): the latents of an absolute pose mostly
encode the head's resting orientation, and a 10 s reference fills only ~1 latent per observed cluster.
7. Dynamics of a person: D = [std_j of the pooled latents over n (population std, ddof 0),
   mean_j |Z[n, j] - Z[n - 1, j]| over consecutive latents of the same clip (pooled; 0 if there is no pair)],
   float64, 2 dz values.
8. Scores: a_i = sum_j |D_Q[j] - D_Ei[j]| (L1); b_i = d(Q, E_i) of step 5. With A = median_i a_i and
   B = median of the finite b_i (numpy's median: the mean of the two middle values for an even count), both floored
   at 1e-12: score_i = a_i / A + b_i / B (+inf where b_i is +inf). If no b_i is finite: score_i = a_i / A.
   Retrieved = argmin score (lowest index on ties). The stored `dynamics` of an entry are computed from its pooled
   training clips by step 7.

Database 3.0.0 adds the rule `pose_descriptor` (tensor `descriptor` present; measured in models/pose.md): the
style families differ in how the head moves per axis, which the reference's raw pose shows directly.
9. Query descriptor q [15] and mean pose qm [3] of the reference's pose (pose[: N w] of each clip, as in step 1) by
   descriptor.py; entry i stores descriptor E_i [15] and mean_pose M_i [3] (its pooled training clips), the
   database stores descriptor_scale s [18] (1.4826 MAD over the entries of the 15 + 3 values) and
   descriptor_weights [w_mean, w_matrix].
10. a_i = (1/15) sum_j |q_j - E_ij| / s_j; the family is family[argmin a] (lowest index on ties), the candidates
    are the entries of that family (all entries if `family` is absent).
11. c_i = a_i + w_mean (1/3) sum_j |qm_j - M_ij| / s_(15 + j) + w_matrix b_i / B (b_i, B as in step 8; the matrix
    term only when w_matrix > 0 and some b_i is finite, +inf where b_i is +inf). Retrieved = the candidate with the
    lowest c (lowest index on ties). Shipped 3.0.0: w_mean 0, w_matrix 1 (the descriptor finds the family, the
    paper's matrix picks the person within it).

Database file (models/pose_styles.amdb, the project's container format, container.py):
    offsets i64 [N + 1], clusters i64 [M], vectors f32 [M, dz], counts i64 [M], embeddings f32 [N, E],
    family i64 [N] (pose archetype index into meta.families), persona i64 [N] (GPT style index);
    entry i = rows offsets[i] .. offsets[i + 1] (clusters ascending); 1.1.0: dynamics f32 [N, 2 dz] and
    meta retrieval = "matrix+dynamics" (absent: the rule of steps 1-6 alone); 3.0.0: descriptor f32 [N, 15],
    mean_pose f32 [N, 3], descriptor_scale f32 [18], descriptor_weights f32 [2] and meta retrieval =
    "pose_descriptor" (steps 9-11).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..common import log, sha256_file
from ..container import read_container, write_container
from ..versions import POSE_STYLES_VERSION
from .data import ensure_features, load_items, shipped_encoder_sha
from .descriptor import DIM, pose_descriptor, robust_scale
from .gpt import load_gpt
from .onnx_vq import OnnxVQ
from .vq import load_vq

N_CLUSTERS = 512
KMEANS = "models/speech_encoder.kmeans512.npy"
RULE = ("common-cluster mean row-L1 (mean over clusters observed in both of sum_j |q-e|); no common cluster -> inf; "
        "all inf -> L1 of count-weighted mean latents; ties -> lowest index")
DESC_RULE = ("family = that of the entry nearest by a = mean |q - e| / scale over the 15 log pose-motion values "
             "(descriptor.py); within it argmin a + w_mean x mean |mean pose difference| / scale + w_matrix x "
             "style-matrix distance / median; see pose/style.py steps 9-11")
DYN_RULE = ("score = L1(dynamics) / median + style-matrix distance / median of the finite ones; dynamics = "
            "[population std of the pooled latents, mean |z_n - z_(n-1)| within clips]; see pose/style.py steps 7-8")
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


def dynamics(latents_per_clip) -> np.ndarray:
    """Step 7: [std of the pooled latents, mean |z_n - z_(n-1)| within clips] (float64, 2 dz)."""
    z = np.concatenate([np.asarray(x, np.float64) for x in latents_per_clip])
    deltas = [np.abs(np.diff(np.asarray(x, np.float64), axis=0)) for x in latents_per_clip if len(x) > 1]
    d = np.concatenate(deltas).mean(0) if deltas else np.zeros(z.shape[1])
    return np.concatenate([z.std(0), d])


def combined_scores(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Step 8: a = dynamics L1 per entry, b = style-matrix distances (inf: no common cluster)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    sa = max(float(np.median(a)), 1e-12)
    fin = np.isfinite(b)
    if not fin.any():
        return a / sa
    sb = max(float(np.median(b[fin])), 1e-12)
    return a / sa + b / sb


def retrieve_combined(db: dict, qc, qv, qn, qdyn) -> tuple[int, np.ndarray]:
    """Rule `matrix+dynamics` -> (index, scores)."""
    _, b = retrieve({k: db[k] for k in ("offsets", "clusters", "vectors", "counts")}, qc, qv, qn)
    a = np.abs(db["dynamics"].astype(np.float64) - qdyn[None]).sum(1)
    s = combined_scores(a, b)
    return int(np.argmin(s)), s


def descriptor_distances(db: dict, q_desc) -> np.ndarray:
    """Step 10: a_i, the mean scaled L1 between the query's and each entry's descriptor."""
    s = db["descriptor_scale"].astype(np.float64)
    return (np.abs(db["descriptor"].astype(np.float64) - np.asarray(q_desc, np.float64)[None]) / s[None, :DIM]).mean(1)


def descriptor_scores(db: dict, q_desc, q_mean, b=None) -> np.ndarray:
    """Step 11: the `pose_descriptor` scores c of every entry (b: the step-5 distances, needed when w_matrix > 0)."""
    s = db["descriptor_scale"].astype(np.float64)
    w_mean, w_matrix = (float(x) for x in db["descriptor_weights"])
    c = descriptor_distances(db, q_desc)
    if w_mean > 0:
        c = c + w_mean * (np.abs(db["mean_pose"].astype(np.float64) - np.asarray(q_mean, np.float64)[None])
                          / s[None, DIM:]).mean(1)
    if w_matrix > 0 and b is not None:
        b = np.asarray(b, np.float64)
        fin = np.isfinite(b)
        if fin.any():
            c = c + w_matrix * b / max(float(np.median(b[fin])), 1e-12)
    return c


def retrieve_descriptor(db: dict, qc, qv, qn, q_desc, q_mean) -> tuple[int, np.ndarray]:
    """Rule `pose_descriptor` (steps 9-11) -> (index, scores c of every entry)."""
    b = None
    if float(db["descriptor_weights"][1]) > 0:
        _, b = retrieve({k: db[k] for k in ("offsets", "clusters", "vectors", "counts")}, qc, qv, qn)
    c = descriptor_scores(db, q_desc, q_mean, b)
    if "family" not in db:
        return int(np.argmin(c)), c
    fam = db["family"]
    cand = np.flatnonzero(fam == fam[int(np.argmin(descriptor_distances(db, q_desc)))])
    return int(cand[np.argmin(c[cand])]), c


def add_descriptors(db: dict, pose_clips_per_entry, w_mean: float, w_matrix: float) -> dict:
    """Database 3.0.0 tensors (steps 9-11) from each entry's pose clips, added to `db` (returned)."""
    rows = [pose_descriptor(clips) for clips in pose_clips_per_entry]
    desc = np.stack([d for d, _ in rows])
    mean = np.stack([m for _, m in rows])
    _, sd = robust_scale(desc)
    _, sm = robust_scale(mean)
    db = dict(db)
    db.update({"descriptor": desc.astype(np.float32), "mean_pose": mean.astype(np.float32),
               "descriptor_scale": np.concatenate([sd, sm]).astype(np.float32),
               "descriptor_weights": np.array([w_mean, w_matrix], np.float32)})
    return db


def query_from_clips(vq, clips, kmeans, with_dynamics=False):
    """clips: list of (pose, features) -> (clusters, vectors, counts) pooled over the clips (+ dynamics)."""
    zs, ls = zip(*[clip_latents(vq, p, f, kmeans) for p, f in clips])
    m = style_matrix(np.concatenate(zs), np.concatenate(ls))
    return (*m, dynamics(zs)) if with_dynamics else m


def build_db(vq, gpt, items, kmeans, entries="persona", descriptor_weights=None):
    """Database entries per neutral persona (pooled over its training utterances) or per training sequence; with
    `descriptor_weights` (w_mean, w_matrix) also the 3.0.0 tensors of rule `pose_descriptor`."""
    personas = list(gpt.personas)
    groups = {}
    for it in items:
        key = it["persona"] if entries == "persona" else it["id"]
        groups.setdefault(key, []).append(it)
    offsets, cls, vecs, cnts, pidx, fam, dyns, poses = [0], [], [], [], [], [], [], []
    for key in sorted(groups):
        its = sorted(groups[key], key=lambda x: x["id"])
        if its[0]["persona"] not in personas:  # only in smoke tests with a partial GPT
            continue
        c, v, n, dyn = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], kmeans, True)
        dyns.append(dyn)
        poses.append([it["pose"] for it in its])
        cls.append(c)
        vecs.append(v)
        cnts.append(n)
        offsets.append(offsets[-1] + len(c))
        pidx.append(personas.index(its[0]["persona"]))
        a = its[0]["archetype"]
        fam.append(FAMILIES.index(a) if a in FAMILIES else -1)
    with torch.no_grad():
        emb = gpt.style_embedding(torch.tensor(pidx)).numpy().astype(np.float32)
    db = {"offsets": np.array(offsets, np.int64), "clusters": np.concatenate(cls), "vectors": np.concatenate(vecs),
          "counts": np.concatenate(cnts), "embeddings": emb, "family": np.array(fam, np.int64),
          "persona": np.array(pidx, np.int64), "dynamics": np.stack(dyns).astype(np.float32)}
    if descriptor_weights is not None:
        db = add_descriptors(db, poses, *descriptor_weights)
    return db


def db_meta(vq, gpt, entries, encoder_sha, vq_sha, gpt_sha=None, extra=None, version=POSE_STYLES_VERSION,
            rule="matrix+dynamics"):
    m = {"role": "pose_styles", "version": version, "dz": vq.cfg.dz, "n_clusters": N_CLUSTERS,
         "frames_per_code": vq.cfg.w, "retrieval_rule": RULE, "retrieval": rule,
         "retrieval_dynamics": DYN_RULE, "latent_label": "mode of the 2w encoder-frame clusters "
         "(ties lowest id)", "entries": entries, "families": ",".join(FAMILIES), "encoder_sha256": encoder_sha,
         "vq_sha256": vq_sha, "style_dim": int(gpt.cfg.style_dim), "kmeans": "speech_encoder.kmeans512.npy",
         "personas": ",".join(gpt.personas)}
    if gpt_sha:
        m["gpt_sha256"] = gpt_sha
    if rule == "pose_descriptor":
        m["retrieval_descriptor"] = DESC_RULE
    m.update(extra or {})
    return m


def write_db(path, db, meta):
    write_container(path, db, meta)


def read_db(path):
    return read_container(path)


def retrieve_any(db: dict, qc, qv, qn, qdyn, q_pose_clips=None):
    """The database's rule: `pose_descriptor` when it stores descriptors (q_pose_clips: the query's pose clips),
    `matrix+dynamics` when it stores dynamics, else steps 1-6."""
    if "descriptor" in db and q_pose_clips is not None:
        return retrieve_descriptor(db, qc, qv, qn, *pose_descriptor(q_pose_clips))
    if "dynamics" in db:
        return retrieve_combined(db, qc, qv, qn, qdyn)
    return retrieve(db, qc, qv, qn)


def retrieval_eval(vq, db, items, kmeans, by="persona"):
    """Per reference persona (all its clips of `items` pooled): retrieved entry and whether its family matches."""
    groups = {}
    for it in items:
        groups.setdefault(it["persona"], []).append(it)
    res = []
    for p, its in sorted(groups.items()):
        its = sorted(its, key=lambda x: x["id"])
        q = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], kmeans, True)
        i, d = retrieve_any(db, *q, q_pose_clips=[it["pose"] for it in its])
        fam = FAMILIES.index(its[0]["archetype"]) if its[0]["archetype"] in FAMILIES else -1
        res.append({"persona": p, "family": fam, "retrieved": i, "retrieved_family": int(db["family"][i]),
                    "ok": bool(int(db["family"][i]) == fam), "clusters": int(len(q[0]))})
    acc = float(np.mean([r["ok"] for r in res])) if res else float("nan")
    return acc, res


def build_db_file(corpus, features, vq_path, gpt_path, out, entries="persona",
                  version=POSE_STYLES_VERSION, descriptor_weights=None) -> dict:
    """The style database of the VQ / GPT checkpoints from the corpus' train split, written to `out` (with the
    sha256 of the shipped ONNX files next to it and the family accuracy on the adapt split); returns its meta.
    `descriptor_weights` (w_mean, w_matrix): rule `pose_descriptor` (3.0.0), else `matrix+dynamics`."""
    vq, gpt = load_vq(vq_path), load_gpt(gpt_path)
    km = np.load(KMEANS)
    ensure_features(corpus, ["train", "adapt"], features, log=log)
    tr = load_items(corpus, ["train"], vq.cfg.w, features, log=log)
    db = build_db(vq, gpt, tr, km, entries, descriptor_weights=descriptor_weights)
    meta = db_meta(vq, gpt, entries, shipped_encoder_sha(), sha256_file(vq_path), sha256_file(gpt_path),
                   version=version, rule="pose_descriptor" if descriptor_weights is not None else "matrix+dynamics")
    for n in ("pose_vq_encoder.onnx", "pose_gpt_step.onnx"):  # the shipped files next to the database
        q = Path(out).parent / n
        if q.exists():
            meta[n.replace(".onnx", "_onnx_sha256")] = sha256_file(q)
    ad = load_items(corpus, ["adapt"], vq.cfg.w, features)
    acc, _ = retrieval_eval(vq, db, ad, km)
    meta["retrieval_family_accuracy_adapt"] = acc
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    write_db(out, db, meta)
    log(f"{out}: {len(db['offsets']) - 1} entries, {len(db['clusters'])} rows, family accuracy on adapt {acc:.3f}")
    return meta


def upgrade_db(from_db, vq_onnx, corpus, features, out, version=POSE_STYLES_VERSION) -> dict:
    """Database 1.1.0 (format) from a 1.0.0 file and the shipped VQ encoder ONNX (no training checkpoints needed):
    the same entries, embeddings and families; the style matrices recomputed (checked against the stored ones) and
    the dynamics added. Written to `out` with version `version`; returns its meta."""
    old, meta = read_db(from_db)
    vq = OnnxVQ(vq_onnx)
    km = np.load(KMEANS)
    personas = meta["personas"].split(",")
    tr = load_items(corpus, ["train"], vq.cfg.w, features, mel_cache=None, log=log)
    groups = {}
    for it in tr:
        groups.setdefault(it["persona"], []).append(it)
    off, cls, vecs, cnts, dyns, pidx = [0], [], [], [], [], []
    for key in sorted(groups):
        if key not in personas:
            continue
        its = sorted(groups[key], key=lambda x: x["id"])
        c, v, n, d = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], km, True)
        cls.append(c); vecs.append(v); cnts.append(n); dyns.append(d)
        off.append(off[-1] + len(c))
        pidx.append(personas.index(key))
    new = {"offsets": np.array(off, np.int64), "clusters": np.concatenate(cls), "vectors": np.concatenate(vecs),
           "counts": np.concatenate(cnts)}
    if not np.array_equal(np.array(pidx), old["persona"]):
        raise SystemExit("the training personas differ from the old database's (another corpus?)")
    # Frame clusters can flip between near-equidistant centroids when the features differ in the last bits
    # (onnxruntime kernels differ between CPUs), so entries are compared, not required to be equal.
    same, worst = 0, 0.0
    for i in range(len(off) - 1):
        sn, so = slice(off[i], off[i + 1]), slice(old["offsets"][i], old["offsets"][i + 1])
        if np.array_equal(new["clusters"][sn], old["clusters"][so]) and np.array_equal(new["counts"][sn],
                                                                                         old["counts"][so]):
            same += 1
            worst = max(worst, float(np.abs(new["vectors"][sn] - old["vectors"][so]).max()))
    log(f"{same} of {len(off) - 1} entries have the old clusters and counts (their vectors within {worst:.2e})")
    db = {k: old[k] for k in ("embeddings", "family", "persona")}
    db.update(new)
    db["dynamics"] = np.stack(dyns).astype(np.float32)
    meta = dict(meta, version=version, retrieval="matrix+dynamics", retrieval_dynamics=DYN_RULE,
                pose_vq_encoder_onnx_sha256=sha256_file(vq_onnx))
    ad = load_items(corpus, ["adapt"], vq.cfg.w, features, mel_cache=None)
    acc, _ = retrieval_eval(vq, db, ad, km)
    meta["retrieval_family_accuracy_adapt"] = acc
    write_db(out, db, meta)
    log(f"{out}: {len(off) - 1} entries; family accuracy on adapt {acc:.3f}")
    return meta
