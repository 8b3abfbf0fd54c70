"""Tables 1 / 3 evaluation from the shipped ONNX files alone (no training checkpoints): FID / LSD / Div / bias error
of sampled head motion on the stylized personas' held-out sentences, for the retrieval rules of the database
(pose_descriptor where it stores descriptors, matrix+dynamics, matrix, a random entry). Encoder features missing
from the cache are computed first with the shipped encoder (pose/data.py: ensure_features).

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
from .data import ensure_features, load_items
from .onnx_vq import OnnxVQ
from .descriptor import pose_descriptor
from .retrieval_study import first_seconds
from .style import KMEANS, query_from_clips, read_db, retrieve, retrieve_combined, retrieve_descriptor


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


class Shipped:
    """The pose files of a models folder, loaded once: the GPT step graph and its metadata, the VQ decoder and
    encoder, the style database and the speech k-means. `descriptor_weights` (w_mean, w_matrix) overrides the
    database's within-family weights of rule pose_descriptor in memory (a study; the file is not changed)."""

    def __init__(self, models, descriptor_weights=None):
        models = Path(models)
        self.models = models
        self.gpt = ort_session(models / "pose_gpt_step.onnx")
        self.meta = self.gpt.get_modelmeta().custom_metadata_map
        self.dec = ort_session(models / "pose_vq_decoder.onnx")
        self.vq = OnnxVQ(models / "pose_vq_encoder.onnx")
        self.db, self.dbm = read_db(models / "pose_styles.amdb")
        if descriptor_weights is not None:
            if "descriptor" not in self.db:
                raise ValueError("descriptor weights need a database with descriptors (3.0.0 on)")
            self.db["descriptor_weights"] = np.asarray(descriptor_weights, np.float32)
        self.km = np.load(models / Path(KMEANS).name)

    def descriptor_weights(self):
        dw = self.db.get("descriptor_weights")
        return None if dw is None else [float(x) for x in dw]

    def generate(self, items, entry_of, temperature, top_k, seed) -> list:
        """One rollout per item (seed + its index) with the style of database entry entry_of[persona], decoded."""
        out = []
        for k, it in enumerate(items):
            style = self.db["embeddings"][entry_of[it["persona"]]]
            codes = rollout(self.gpt, self.meta, it["features"], it["mel"], style, temperature, top_k, seed + k)
            out.append(self.dec.run(None, {"codes": codes[None]})[0][0])
        return out


def mean_std_runs(runs: list[dict]) -> dict:
    """Per metric of the runs: mean, population std and the runs' values."""
    return {m: {"mean": float(np.mean([r[m] for r in runs])), "std": float(np.std([r[m] for r in runs])),
                "runs": [r[m] for r in runs]} for m in runs[0]}


def parse_sampling_configs(text: str) -> list[tuple[float, int]]:
    """"T:K,T:K,..." -> [(temperature, top_k)]; K may be left out (= 0, every code). A bad item is an error that
    names it, not a silent skip."""
    out = []
    for item in (x.strip() for x in text.split(",")):
        t, _, k = item.partition(":")
        try:
            temperature, top_k = float(t), int(k or 0)
        except ValueError:
            raise ValueError(f"sampling config {item!r} is not TEMPERATURE:TOP_K (e.g. 0.85:192)") from None
        if not np.isfinite(temperature) or temperature < 0 or top_k < 0:
            raise ValueError(f"sampling config {item!r}: temperature and top_k must be finite and >= 0")
        out.append((temperature, top_k))
    return out


def parse_descriptor_weights(text: str) -> tuple[float, float]:
    """"W_MEAN:W_MATRIX" -> (w_mean, w_matrix), both finite and >= 0, or a ValueError naming the value."""
    wm, sep, wx = text.partition(":")
    try:
        w = (float(wm), float(wx))
    except ValueError:
        w = None
    if not sep or w is None or not all(np.isfinite(x) and x >= 0 for x in w):
        raise ValueError(f"descriptor weights {text!r}: expected W_MEAN:W_MATRIX, two numbers >= 0, e.g. 1:0")
    return w


def evaluate_shipped(models, corpus, features, seed=0, json_out=None, temperature=None, top_k=None,
                     rules=None, descriptor_weights=None) -> dict:
    """Tables 1 / 3 metrics of the shipped ONNX files and database in `models` for each retrieval rule
    (pose_descriptor, matrix+dynamics, matrix, a random entry; `rules` keeps a subset); written to `json_out`
    (JSON) when given. `temperature` / `top_k` override the GPT metadata's sampling (a sweep; the runtime reads
    the metadata). `descriptor_weights` (w_mean, w_matrix) overrides the database's within-family weights of rule
    pose_descriptor (a study; the file is not changed)."""
    torch_threads(1)
    models = Path(models)
    rng = np.random.default_rng(seed)
    sh = Shipped(models, descriptor_weights)
    meta, vq, db, dbm, km = sh.meta, sh.vq, sh.db, sh.dbm, sh.km
    w = vq.cfg.w
    temperature = float(meta["temperature"]) if temperature is None else float(temperature)
    top_k = int(meta["top_k"]) if top_k is None else int(top_k)
    # a fresh corpus has no cached encoder features: encode what is missing (the shipped encoder)
    ensure_features(corpus, ["train", "val", "adapt", "adapt_test"], features, models / "speech_encoder.onnx", log)
    tr = load_items(corpus, ["train"], w, features, log=log)
    va = load_items(corpus, ["val"], w, features)
    ad = load_items(corpus, ["adapt"], w, features)
    at = load_items(corpus, ["adapt_test"], w, features)
    res = {"temperature": temperature, "top_k": top_k, "database_version": dbm.get("version"),
           "utterances": len(at), "seed": seed}
    if "descriptor_weights" in db:
        res["descriptor_weights"] = sh.descriptor_weights()
    # retrieval per stylized persona, by each rule
    by = {}
    for it in sorted(ad, key=lambda x: x["id"]):
        by.setdefault(it["persona"], []).append(it)
    picks = ({"pose_descriptor": {}} if "descriptor" in db else {}) | {"matrix+dynamics": {}, "matrix": {}}
    for p, its in by.items():
        c, v, n, d = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], km, True)
        if "descriptor" in db:
            picks["pose_descriptor"][p] = retrieve_descriptor(db, c, v, n, *pose_descriptor([it["pose"] for it in its]))[0]
        picks["matrix"][p] = retrieve(db, c, v, n)[0]
        picks["matrix+dynamics"][p] = retrieve_combined(db, c, v, n, d)[0] if "dynamics" in db else picks["matrix"][p]
    n_db = len(db["offsets"]) - 1
    picks["random"] = {p: int(rng.integers(n_db)) for p in sorted(by)}
    if rules:
        unknown = sorted(set(rules) - set(picks))
        if unknown:
            raise ValueError(f"unknown retrieval rule(s) {unknown}; this database has {sorted(picks)}")
        picks = {r: picks[r] for r in picks if r in rules}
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
        gen = sh.generate(at, pk, temperature, top_k, seed)
        f = feat_of(fm, gen)
        res[rule] = {"FID": fid(fg, f), "LSD": lsd(gen), "Div": div(f, rng), "bias_error_deg": bias_err(gen, gt)}
        log(f"{rule}: retrieval {res[f'retrieval_{rule}']:.3f} {res[rule]}")
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def evaluate_seeds(models, corpus, features, seeds, json_out=None, temperature=None, top_k=None, rules=None,
                   descriptor_weights=None) -> dict:
    """evaluate_shipped for each seed of `seeds`; per rule and metric the mean, population std and runs."""
    runs = [evaluate_shipped(models, corpus, features, seed=s, temperature=temperature, top_k=top_k, rules=rules,
                             descriptor_weights=descriptor_weights) for s in seeds]
    first = runs[0]
    rules = [k for k in first if isinstance(first[k], dict) and "FID" in first[k]]
    res = {"seeds": list(seeds), "ground_truth": first["ground_truth"],
           "fid_feature_model_train_acc": first["fid_feature_model_train_acc"], "utterances": first["utterances"],
           "temperature": first["temperature"], "top_k": first["top_k"],
           "database_version": first["database_version"],
           "command": "python -m adamesh_train.pose evaluate-onnx --seeds " + ",".join(str(s) for s in seeds)
           + (f" --temperature {temperature}" if temperature is not None else "")
           + (f" --top-k {top_k}" if top_k is not None else "") + (f" --rules {','.join(rules)}" if rules else "")
           + (f" --descriptor-weights {descriptor_weights[0]:g}:{descriptor_weights[1]:g}"
              if descriptor_weights else "")}
    if "descriptor_weights" in first:
        res["descriptor_weights"] = first["descriptor_weights"]
    for rule in rules:
        res[rule] = mean_std_runs([r[rule] for r in runs])
        res[rule]["retrieval_family_accuracy_adapt"] = first[f"retrieval_{rule}"] if rule != "random" else \
            float(np.mean([r["retrieval_random"] for r in runs]))
    if json_out:
        Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def sampling_sweep(models, corpus, features, configs, seeds, split="adapt_test", json_out=None,
                   descriptor_weights=None) -> dict:
    """FID / LSD / Div / bias error of the shipped files in `models` under each sampling (temperature, top_k) of
    `configs`, over `seeds`, with the style the database's own rule retrieves. `split` "adapt_test": the stylized
    personas (reference = their pooled adapt clips, held out = adapt_test, as evaluate-onnx); "test": the 24 unseen
    test personas (reference = their first ~10 s of `test` utterances, held out = the rest). The data and the FID
    feature model are loaded once; each run's rollout is evaluate-onnx's (seed + utterance index). Chooses the
    GPT's sampling (models/pose.md); `set-sampling` writes it. `descriptor_weights` (w_mean, w_matrix) overrides
    the database's within-family weights of rule pose_descriptor, in memory."""
    torch_threads(1)
    models = Path(models)
    sh = Shipped(models, descriptor_weights)
    meta, vq, db, dbm, km = sh.meta, sh.vq, sh.db, sh.dbm, sh.km
    if split not in ("adapt_test", "test"):
        raise ValueError(f"split must be adapt_test or test, not {split!r}")
    splits = ["train", "val"] + (["adapt", "adapt_test"] if split == "adapt_test" else ["test"])
    ensure_features(corpus, splits, features, models / "speech_encoder.onnx", log)
    w = vq.cfg.w
    tr, va = load_items(corpus, ["train"], w, features), load_items(corpus, ["val"], w, features)
    if split == "adapt_test":
        ref, held = load_items(corpus, ["adapt"], w, features), load_items(corpus, ["adapt_test"], w, features)
    else:
        te = load_items(corpus, ["test"], w, features)
        ref = first_seconds(te)
        ids = {it["id"] for it in ref}
        held = [it for it in te if it["id"] not in ids]
    held = sorted(held, key=lambda x: x["id"])
    by = {}
    for it in sorted(ref, key=lambda x: x["id"]):
        by.setdefault(it["persona"], []).append(it)
    pick = {p: shipped_pick(db, vq, km, its)[0] for p, its in by.items()}
    fm, facc = train_feat(tr + va)
    gt = [it["pose"] for it in held]
    fg = feat_of(fm, gt)
    res = {"split": split, "held_out_utterances": len(held), "reference_utterances": len(ref), "seeds": list(seeds),
           "gpt_version": meta.get("version"), "database_version": dbm.get("version"),
           "descriptor_weights": sh.descriptor_weights(),
           "fid_feature_model_train_acc": facc,
           "ground_truth": {"LSD": lsd(gt), "Div": div(fg, np.random.default_rng(0))}, "configs": []}
    for temperature, top_k in configs:
        runs = []
        for s in seeds:
            gen = sh.generate(held, pick, temperature, top_k, s)
            f = feat_of(fm, gen)
            runs.append({"FID": fid(fg, f), "LSD": lsd(gen), "Div": div(f, np.random.default_rng(s)),
                         "bias_error_deg": bias_err(gen, gt)})
        row = {"temperature": temperature, "top_k": top_k} | mean_std_runs(runs)
        log(f"{split} T {temperature} top_k {top_k}: " + ", ".join(f"{m} {row[m]['mean']:.3f} ± {row[m]['std']:.3f}"
                                                                  for m in runs[0]))
        res["configs"].append(row)
        if json_out:
            Path(json_out).write_text(json.dumps(res, indent=1))
    return res


def shipped_pick(db, vq, km, its):
    """The database's own rule for one persona's pooled reference clips -> (entry, rule)."""
    c, v, n, d = query_from_clips(vq, [(it["pose"], it["features"]) for it in its], km, True)
    if "descriptor" in db:
        return retrieve_descriptor(db, c, v, n, *pose_descriptor([it["pose"] for it in its]))[0], "pose_descriptor"
    if "dynamics" in db:
        return retrieve_combined(db, c, v, n, d)[0], "matrix+dynamics"
    return retrieve(db, c, v, n)[0], "matrix"


def curves_plot(models, old_models, corpus, features, personas, out, seed=0) -> dict:
    """Yaw and pitch over time of one held-out (adapt_test) sentence per persona: ground truth, the bundle in
    `models` and the one in `old_models`, each with the style its database's rule retrieves from the persona's
    adapt clips (one sampled rollout, seed `seed`)."""
    import matplotlib  # plotting only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ad = load_items(corpus, ["adapt"], 4, features, mel_cache=None)
    at = sorted(load_items(corpus, ["adapt_test"], 4, features), key=lambda x: x["id"])
    fig, axes = plt.subplots(2, len(personas), figsize=(6 * len(personas), 5.5), squeeze=False)
    info = {}
    for col, p in enumerate(personas):
        its = sorted([it for it in ad if it["persona"] == p], key=lambda x: x["id"])
        utt = [it for it in at if it["persona"] == p][0]
        info[p] = {"sentence": utt["id"], "family": its[0]["archetype"]}
        tracks = {"ground truth": utt["pose"]}
        for label, m in (("new", Path(models)), ("old", Path(old_models))):
            gpt = ort_session(m / "pose_gpt_step.onnx")
            meta = gpt.get_modelmeta().custom_metadata_map
            dec = ort_session(m / "pose_vq_decoder.onnx")
            db, dbm = read_db(m / "pose_styles.amdb")
            vq = OnnxVQ(m / "pose_vq_encoder.onnx")
            km = np.load(m / Path(KMEANS).name)
            i, rule = shipped_pick(db, vq, km, its)
            fam = dbm["families"].split(",")[int(db["family"][i])]
            codes = rollout(gpt, meta, utt["features"], utt["mel"], db["embeddings"][i], float(meta["temperature"]),
                            int(meta["top_k"]), seed)
            name = f"{label}: GPT {meta['version']}, db {dbm['version']} {rule} -> {fam}"
            tracks[name] = dec.run(None, {"codes": codes[None]})[0][0]
            info[p][label] = {"entry": i, "family": fam, "rule": rule, "gpt": meta["version"], "db": dbm["version"]}
        for row, (axis, j) in enumerate((("yaw", 1), ("pitch", 0))):
            ax = axes[row, col]
            for name, tr in tracks.items():
                t = np.arange(len(tr)) / 25.0
                ax.plot(t, tr[:, j], lw=2.0 if name == "ground truth" else 1.2,
                        color="k" if name == "ground truth" else None, label=name)
            ax.set_title(f"{p} ({its[0]['archetype']}), {utt['id']}: {axis}", fontsize=9)
            ax.set_xlabel("s")
            ax.set_ylabel(f"{axis} (deg)")
        axes[0, col].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    log(f"wrote {out}")
    return info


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
