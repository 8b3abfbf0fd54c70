"""Golden vectors for the Rust runtime's agreement tests (tests/fixtures/golden/, container format of
container.py; every expected output computed with onnxruntime on 1 thread from the files in models/):

pose_mel.amdb        audio f32 [S] (1.0 s of a corpus clip, 16 kHz, int16/32768), mel f32 [T, mel_bins]
pose_vq.amdb         enc_pose f32 [1, T, 3] -> enc_latents f32 [1, T/w, dz] (pose_vq_encoder.onnx);
                     dec_codes i64 [1, N] -> dec_pose f32 [1, N w, 3] (pose_vq_decoder.onnx, full sequence);
                     dec_window_pose f32 [N - context_codes, w, 3]: for each n >= context_codes the last w frames of
                     decoding codes [n - context_codes, n] (equal to dec_pose's frames of code n)
pose_gpt.amdb        features f32 [2 w N, 256], mel f32 [2 w N, mel_bins] (an utterance's aligned frames; token n
                     gets frames [2 w (n-1), 2 w n), zeros for n = 0), style f32 [E] (database entry style_index),
                     codes i64 [N] (greedy, top_k 1: argmax, lowest index on ties; code n is fed back as the next
                     step's `code`, the first step's code is bos_id), logits f32 [N, K] (each step's logits),
                     pose f32 [N w, 3] (pose_vq_decoder.onnx on codes, full sequence); N > max_context (rolling);
                     tf_codes_in i64 [N] (teacher forcing: the code fed at step n, bos_id first, then the VQ codes
                     of the utterance's ground-truth pose) -> tf_logits f32 [N, K]
pose_retrieval.amdb  audio f32 [S] and pose f32 [T, 3] of a reference clip (an adapt-split persona), the encoder's
                     features f32 [F, 256] (speech_encoder.onnx, whole clip), frame_clusters i64 [F], latents f32
                     [N, dz], labels i64 [N], clusters i64 [M], vectors f32 [M, dz], counts i64 [M] (its style
                     matrix), distances f32 [entries] (inf where no common cluster), retrieved i64 [1] (index into
                     models/pose_styles.amdb); with dynamics (1.1.0 on) dynamics f32 [2 dz] and scores f32 [entries]
                     (rule matrix+dynamics); with descriptors (3.0.0) descriptor f32 [15] and mean_pose f32 [3] of
                     pose[: N w] (descriptor.py) and descriptor_scores f32 [entries] (rule pose_descriptor, the
                     database's rule, which then gives `retrieved`)
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..common import ort_session, sha256_file
from ..corpus.audio import read_wav
from ..expression.data import Encoder, corpus_rows
from .descriptor import pose_descriptor
from .mel import log_mel, mel_params
from .style import (KMEANS, assign_clusters, dynamics, latent_labels, read_db, retrieve, retrieve_combined,
                    retrieve_descriptor,
                    style_matrix, write_db)


def _pick(corpus, split, min_s=0.0, max_s=99.0):
    rows = [r for r in corpus_rows(corpus, [split]) if min_s <= r["duration_s"] <= max_s]
    return rows[0]


def make_golden(out: Path, models: Path, corpus: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    enc_s = ort_session(models / "pose_vq_encoder.onnx")
    dec_s = ort_session(models / "pose_vq_decoder.onnx")
    gpt_s = ort_session(models / "pose_gpt_step.onnx")
    vm = enc_s.get_modelmeta().custom_metadata_map
    gm = gpt_s.get_modelmeta().custom_metadata_map
    w, ctx = int(vm["frames_per_code"]), int(vm["context_codes"])
    shas = {f"{n}_sha256": sha256_file(models / n) for n in
            ("pose_vq_encoder.onnx", "pose_vq_decoder.onnx", "pose_gpt_step.onnx", "pose_styles.amdb")}
    res = {}

    # mel
    row = _pick(corpus, "val", 3.0, 6.0)
    x, sr = read_wav(corpus / row["wav"])
    a = x[8000:24000].astype(np.float32)
    mel = log_mel(a, int(gm["mel_bins"]))
    write_db(out / "pose_mel.amdb", {"audio": a, "mel": mel}, {"source": row["id"], "offset_samples": 8000, **mel_params(int(gm["mel_bins"]))})
    res["pose_mel.amdb"] = list(mel.shape)

    # vq
    with np.load(corpus / row["npz"]) as z:
        pose = z["pose"].astype(np.float32)
    T = (min(pose.shape[0], 96) // w) * w
    p = pose[None, :T]
    lat = enc_s.run(None, {"pose": p})[0]
    emb = None
    # codes: nearest codebook rows of the latents (as the VQ quantizer)
    codes = None
    try:
        import onnx
        from onnx import numpy_helper
        m = onnx.load(str(models / "pose_vq_decoder.onnx"))
        for init in m.graph.initializer:
            a_ = numpy_helper.to_array(init)
            if a_.ndim == 2 and a_.shape == (int(vm["codebook_size"]), int(vm["latent_dim"])):
                emb = a_
        d = ((lat[0][:, None, :].astype(np.float64) - emb[None].astype(np.float64)) ** 2).sum(-1)
        codes = d.argmin(1)[None].astype(np.int64)
    except Exception:
        codes = np.arange(T // w, dtype=np.int64)[None] % int(vm["codebook_size"])
    dec = dec_s.run(None, {"codes": codes})[0]
    N = codes.shape[1]
    wins = []
    for n in range(ctx, N):
        y = dec_s.run(None, {"codes": codes[:, n - ctx:n + 1]})[0][0]
        wins.append(y[-w:])
    write_db(out / "pose_vq.amdb", {"enc_pose": p, "enc_latents": lat, "dec_codes": codes, "dec_pose": dec,
                                    "dec_window_pose": np.stack(wins)},
             {"source": row["id"], "frames_per_code": w, "context_codes": ctx, **shas})
    res["pose_vq.amdb"] = {"codes": N, "window_max_abs_diff": float(np.abs(np.stack(wins) - dec[0, ctx * w:].reshape(-1, w, 3)).max())}

    # gpt greedy rollout
    db, dbm = read_db(models / "pose_styles.amdb")
    L, H, C, Dh = (int(gm[k]) for k in ("layers", "heads", "max_context", "head_dim"))
    n_tok = C + 16
    feat_root = Path("data/features") / gm["encoder_sha256"][:16]
    rowg = [r for r in corpus_rows(corpus, ["val"]) if r["duration_s"] * 25 / w >= n_tok + 2][0]
    f = np.load(feat_root / f"{rowg['id']}.npy")[: 2 * w * n_tok].astype(np.float32)
    xg, _ = read_wav(corpus / rowg["wav"])
    mg = log_mel(xg, int(gm["mel_bins"]))[: 2 * w * n_tok]
    si = 0
    style = db["embeddings"][si].astype(np.float32)
    w2 = 2 * w
    fz = np.concatenate([np.zeros((w2, f.shape[1]), np.float32), f])
    mz = np.concatenate([np.zeros((w2, mg.shape[1]), np.float32), mg])
    pk = np.zeros((L, H, C, Dh), np.float32)
    pv = pk.copy()
    plen, prev, cs, lg = 0, int(gm["bos_id"]), [], []
    for n in range(n_tok):
        lo, pk, pv = gpt_s.run(None, {"code": np.array([[prev]], np.int64), "position": np.array([n], np.int64),
                                      "features": fz[n * w2:(n + 1) * w2][None], "mel": mz[n * w2:(n + 1) * w2][None],
                                      "style": style[None], "past_key": pk, "past_value": pv,
                                      "past_length": np.array([plen], np.int64)})
        plen = min(plen + 1, C)
        prev = int(np.argmax(lo[0]))
        cs.append(prev)
        lg.append(lo[0])
    cs = np.array(cs, np.int64)
    gpose = dec_s.run(None, {"codes": cs[None]})[0][0]
    # teacher-forced rollout: the fed codes are the VQ codes of the utterance's ground-truth pose (varied inputs)
    with np.load(corpus / rowg["npz"]) as z:
        pg = z["pose"].astype(np.float32)[: n_tok * w]
    lg_ = enc_s.run(None, {"pose": pg[None]})[0][0]
    tf_codes = ((lg_[:, None, :].astype(np.float64) - emb[None]) ** 2).sum(-1).argmin(1).astype(np.int64)
    tf_in = np.concatenate([[int(gm["bos_id"])], tf_codes[:-1]]).astype(np.int64)
    pk = np.zeros((L, H, C, Dh), np.float32)
    pv = pk.copy()
    plen, tfl = 0, []
    for n in range(n_tok):
        lo, pk, pv = gpt_s.run(None, {"code": tf_in[n:n + 1][None], "position": np.array([n], np.int64),
                                      "features": fz[n * w2:(n + 1) * w2][None], "mel": mz[n * w2:(n + 1) * w2][None],
                                      "style": style[None], "past_key": pk, "past_value": pv,
                                      "past_length": np.array([plen], np.int64)})
        plen = min(plen + 1, C)
        tfl.append(lo[0])
    write_db(out / "pose_gpt.amdb", {"features": f, "mel": mg, "style": style, "codes": cs, "logits": np.stack(lg),
                                     "pose": gpose, "tf_codes_in": tf_in, "tf_logits": np.stack(tfl)},
             {"source": rowg["id"], "style_index": si, "top_k": 1, "temperature": 0, "bos_id": int(gm["bos_id"]),
              "max_context": C, "tokens": n_tok, **shas})
    res["pose_gpt.amdb"] = {"tokens": n_tok, "distinct_codes": int(len(set(cs.tolist()))),
                            "distinct_tf_codes": int(len(set(tf_in.tolist())))}

    # retrieval
    rr = _pick(corpus, "adapt", 3.0, 6.0)
    xa, _ = read_wav(corpus / rr["wav"])
    enc = Encoder(models / "speech_encoder.onnx")
    fa = enc(xa)
    with np.load(corpus / rr["npz"]) as z:
        pa = z["pose"].astype(np.float32)
    Na = min(fa.shape[0] // 2, pa.shape[0]) // w
    km = np.load(models / Path(KMEANS).name)
    fc = assign_clusters(fa, km)
    la = enc_s.run(None, {"pose": pa[None, : Na * w]})[0][0]
    lab = latent_labels(fc, Na, w)
    c, v, cnt = style_matrix(la, lab)
    idx, dist = retrieve(db, c, v, cnt)
    extra = {}
    if "dynamics" in db:  # database 1.1.0: rule matrix+dynamics
        dyn = dynamics([la])
        idx, sc = retrieve_combined(db, c, v, cnt, dyn)
        extra = {"dynamics": dyn.astype(np.float32), "scores": sc.astype(np.float32)}
    if "descriptor" in db:  # database 3.0.0: rule pose_descriptor
        qd, qm = pose_descriptor([pa[: Na * w]])
        idx, ds = retrieve_descriptor(db, c, v, cnt, qd, qm)
        extra.update({"descriptor": qd.astype(np.float32), "mean_pose": qm.astype(np.float32),
                      "descriptor_scores": ds.astype(np.float32)})
    write_db(out / "pose_retrieval.amdb", {"audio": xa.astype(np.float32), "pose": pa, "features": fa.astype(np.float32),
                                           "frame_clusters": fc, "latents": la, "labels": lab, "clusters": c,
                                           "vectors": v, "counts": cnt, "distances": dist.astype(np.float32),
                                           "retrieved": np.array([idx], np.int64), **extra},
             {"source": rr["id"], "persona": rr["persona"], "frames_per_code": w, **shas})
    res["pose_retrieval.amdb"] = {"retrieved": idx, "clusters": int(len(c)), "persona": rr["persona"]}
    res["bytes"] = {p.name: p.stat().st_size for p in sorted(out.glob("pose_*.amdb"))}
    res["total_bytes"] = sum(res["bytes"].values())
    return res
