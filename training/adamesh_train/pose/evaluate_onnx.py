"""Tables 1 / 3 evaluation from the shipped ONNX files alone (no training checkpoints): FID / LSD / Div / bias error
of sampled head motion on the stylized personas' held-out sentences, for the retrieval rules of the database.

    python -m adamesh_train.pose evaluate-onnx [--models models] [--json models/pose.eval_onnx.json]

Same protocol as `pose evaluate` (evaluate.py): styles retrieved from each persona's pooled `adapt` clips, one
rollout per `adapt_test` utterance (temperature / top_k of the GPT's metadata, seed + utterance index), the FID
feature model trained on ground-truth train + val windows. The rollout is the runtime's: the single-step graph with
its rolling cache, token n fed the audio window [8 (n - 1), 8 n) (zeros for n = 0), then the full VQ decode.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..common import log, ort_session, torch_threads
from .evaluate import bias_err, div, feat_of, fid, lsd, train_feat
from .gpt import sample_logits
from .data import load_items
from .onnx_vq import OnnxVQ
from .style import KMEANS, query_from_clips, read_db, retrieve, retrieve_combined


def rollout(sess, meta, features, mel, style, temperature, top_k, seed):
    L, H, C, Dh = (int(meta[k]) for k in ("layers", "heads", "max_context", "head_dim"))
    w2 = int(meta["audio_window_frames"])
    bos = int(meta["bos_id"])
    n_tok = features.shape[0] // w2
    f = np.concatenate([np.zeros((w2, features.shape[1]), np.float32), features[: (n_tok - 1) * w2]])
    m = np.concatenate([np.zeros((w2, mel.shape[1]), np.float32), mel[: (n_tok - 1) * w2]])
    pk = np.zeros((L, H, C, Dh), np.float32)
    pv = pk.copy()
    rng = np.random.default_rng(seed)
    prev, plen, codes = bos, 0, []
    st = np.asarray(style, np.float32).reshape(1, -1)
    for n in range(n_tok):
        lo, pk, pv = sess.run(None, {"code": np.array([[prev]], np.int64), "position": np.array([n], np.int64),
                                     "features": f[n * w2:(n + 1) * w2][None], "mel": m[n * w2:(n + 1) * w2][None],
                                     "style": st, "past_key": pk, "past_value": pv,
                                     "past_length": np.array([plen], np.int64)})
        plen = min(plen + 1, C)
        prev = sample_logits(lo[0], temperature, top_k, rng)
        codes.append(prev)
    return np.array(codes, np.int64)


def evaluate_shipped(models, corpus, features, seed=0, json_out=None) -> dict:
    """Tables 1 / 3 metrics of the shipped ONNX files and database in `models` for each retrieval rule
    (matrix+dynamics, matrix, a random entry); written to `json_out` (JSON) when given."""
    torch_threads(1)
    models = Path(models)
    rng = np.random.default_rng(seed)
    gpt = ort_session(models / "pose_gpt_step.onnx")
    meta = gpt.get_modelmeta().custom_metadata_map
    dec = ort_session(models / "pose_vq_decoder.onnx")
    vq = OnnxVQ(models / "pose_vq_encoder.onnx")
    w = vq.cfg.w
    db, dbm = read_db(models / "pose_styles.amdb")
    km = np.load(models / Path(KMEANS).name)
    temperature, top_k = float(meta["temperature"]), int(meta["top_k"])
    tr = load_items(corpus, ["train"], w, features, log=log)
    va = load_items(corpus, ["val"], w, features)
    ad = load_items(corpus, ["adapt"], w, features)
    at = load_items(corpus, ["adapt_test"], w, features)
    res = {"temperature": temperature, "top_k": top_k, "database_version": dbm.get("version"),
           "utterances": len(at), "seed": seed}
    # retrieval per stylized persona, by each rule
    by = {}
    for it in sorted(ad, key=lambda x: x["id"]):
        by.setdefault(it["persona"], []).append(it)
    picks = {"matrix+dynamics": {}, "matrix": {}}
    for p, its in by.items():
        c, v, n, d = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], km, True)
        picks["matrix"][p] = retrieve(db, c, v, n)[0]
        picks["matrix+dynamics"][p] = retrieve_combined(db, c, v, n, d)[0] if "dynamics" in db else picks["matrix"][p]
    n_db = len(db["offsets"]) - 1
    picks["random"] = {p: int(rng.integers(n_db)) for p in sorted(by)}
    fam_of = {it["persona"]: it["archetype"] for it in ad}
    families = dbm["families"].split(",")
    for rule, pk in picks.items():
        res[f"retrieval_{rule}"] = float(np.mean([families[db["family"][i]] == fam_of[p] for p, i in pk.items()]))
    fm, facc = train_feat(tr + va)
    res["fid_feature_model_train_acc"] = facc
    gt = [it["pose"] for it in at]
    fg = feat_of(fm, gt)
    res["ground_truth"] = {"LSD": lsd(gt), "Div": div(fg, rng), "windows": int(len(fg))}
    for rule, pk in picks.items():
        gen = []
        for k, it in enumerate(at):
            codes = rollout(gpt, meta, it["features"], it["mel"], db["embeddings"][pk[it["persona"]]], temperature,
                            top_k, seed + k)
            gen.append(dec.run(None, {"codes": codes[None]})[0][0])
        f = feat_of(fm, gen)
        res[rule] = {"FID": fid(fg, f), "LSD": lsd(gen), "Div": div(f, rng), "bias_error_deg": bias_err(gen, gt)}
        log(f"{rule}: retrieval {res[f'retrieval_{rule}']:.3f} {res[rule]}")
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def tsne_plot(models, out, seed=0) -> Path:
    """Fig. 4d: t-SNE of the database's style matrices (eq. 3, dense 512 x dz with zeros where unobserved) and of
    its dynamics descriptors, coloured by style family."""
    import matplotlib  # plotting only: the other functions run without it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from sklearn.manifold import TSNE  # optional: only the t-SNE figure needs it

    db, meta = read_db(Path(models) / "pose_styles.amdb")
    families = meta["families"].split(",")
    off = db["offsets"]
    dense = []
    for i in range(len(off) - 1):
        s = np.zeros((512, db["vectors"].shape[1]))
        s[db["clusters"][off[i]:off[i + 1]]] = db["vectors"][off[i]:off[i + 1]]
        dense.append(s.ravel())
    views = [("style matrices (eq. 3)", np.stack(dense))]
    if "dynamics" in db:
        d = db["dynamics"].astype(np.float64)
        views.append(("latent dynamics (1.1.0)", (d - d.mean(0)) / (d.std(0) + 1e-9)))
    fig, axes = plt.subplots(1, len(views), figsize=(6 * len(views), 5))
    axes = np.atleast_1d(axes)
    fam = db["family"]
    for ax, (title, x) in zip(axes, views):
        p = TSNE(n_components=2, perplexity=30, init="pca", random_state=seed).fit_transform(x)
        for f, name in enumerate(families):
            ax.scatter(p[fam == f, 0], p[fam == f, 1], s=12, label=name)
        ax.set_title(f"t-SNE of the {len(x)} database entries: {title}", fontsize=9)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    log(f"wrote {out}")
    return out
