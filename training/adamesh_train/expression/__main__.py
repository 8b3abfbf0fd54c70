"""Expression adapter (AdaMesh Sec. 3.1) with MoLoRA personalization.

    python -m adamesh_train.expression pretrain --corpus data/corpus --encoder models/speech_encoder.onnx \
        --out data/checkpoints/expression [--steps 3000 --time-limit 1800]
    python -m adamesh_train.expression adapt --model data/checkpoints/expression/best.pt \
        --encoder ENC.onnx --audio ref.wav --track ref.csv|ref.jsonl --out me.profile [--mode molora|lora|full]
    python -m adamesh_train.expression adapt --model ... --encoder ... --corpus data/corpus --persona ps003 --out ps003.profile
    python -m adamesh_train.expression export --model best.pt --out models/expression.onnx [--profile me.profile]
    python -m adamesh_train.expression export-step --model models/expression.weights.amdb \
        --parent models/expression.onnx --out models/expression.step.onnx     (one frame per call, with caches)
    python -m adamesh_train.expression evaluate --model best.pt --encoder ENC.onnx --corpus data/corpus \
        --persona ps003 [--modes molora,lora,full] [--json out.json]
    python -m adamesh_train.expression tables {table,curve,ranks,real,plot} ...   (expression/tables.py; also
        python -m adamesh_train.expression.tables ...)
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from math import gcd
from pathlib import Path

import numpy as np
import torch
from scipy.signal import resample_poly

from ..arkit import SAMPLE_RATE
from ..common import log, sha256_file, torch_threads
from ..versions import EXPRESSION_VERSION
from . import data as D
from . import molora
from . import tables
from .evaluate import evaluate_condition, metrics, predict
from .export import check_onnx, checkpoint_meta, export_onnx, onnx_meta, time_window
from .model import ExpressionConfig
from .personalize import apply_profile, make_profile, profile_model_meta, weights_sha256
from .step import check_step, export_step
from .train import adapt, load_checkpoint, pretrain


def _encoder(a):
    return D.Encoder(a.encoder)


def cmd_pretrain(a):
    enc = _encoder(a)
    rows = D.corpus_rows(a.corpus, ("train", "val"))
    if a.limit:
        rows = rows[: a.limit]
    log(f"{len(rows)} rows; features from {enc.path} (sha {enc.sha256[:16]}, dim {enc.feature_dim})")
    items = D.load_items(a.corpus, rows, enc, a.features, log=log, aug_copies=a.aug_copies)
    train = [it for it in items if it["split"] == "train"]
    val = [it for it in items if it["split"] == "val"][: a.val_limit]
    real_train = 0
    if a.real_train:
        # Recorded speech with alignment-made tracks: only the prompts the encoder trained on (reliable
        # transcripts, not in its held-out fifth), so that `tables real --heldout` stays unseen by both models.
        from ..encoder.data import encoder_split

        rrows = [r for r in D.corpus_rows(a.corpus, ("real",)) if encoder_split(r) == "train"]
        ritems = D.load_items(a.corpus, rrows, enc, a.features, log=log, aug_copies=a.aug_copies)
        train += ritems
        real_train = len(ritems)
        log(f"+ {real_train} recorded (real split) utterances in training")
    cfg = ExpressionConfig(feature_dim=enc.feature_dim, width=a.width, heads=a.heads, audio_layers=a.audio_layers,
                           decoder_layers=a.decoder_layers, style_layers=a.style_layers, band=a.band,
                           use_identity=not a.no_identity, use_style=not a.no_style)
    bil, vow = D.phone_sets(a.corpus)
    pretrain(train, val, Path(a.out), cfg, steps=a.steps, batch=a.batch, crop=a.crop, lr=a.lr, seed=a.seed,
             ckpt_every_s=a.ckpt_every, time_limit_s=a.time_limit, log=log, bilabial=bil,
             vowel=vow, vowel_weight=a.vowel_weight,
             lip_weight=a.lip_weight, bilabial_weight=a.bilabial_weight, time_schedule=a.time_schedule,
             init=a.init, extra={"encoder": str(enc.path), "encoder_sha256": enc.sha256, "corpus": str(a.corpus),
                    "train_utterances": len(train), "val_utterances": len(val), "aug_copies": a.aug_copies,
                    "real_train_utterances": real_train, "init": str(a.init) if a.init else None})


def cmd_cache_features(a):
    """Fills the feature cache of --encoder (clean features of the given splits, plus `--aug-copies` augmented
    copies of the train split and of the real prompts the encoder trained on) for shard `--shard i/n`: n processes
    with different i share the work (disjoint utterances, so no two write one file)."""
    from ..encoder.data import encoder_split

    enc = _encoder(a)
    i, n = (int(v) for v in a.shard.split("/"))
    rows = D.corpus_rows(a.corpus, tuple(a.splits.split(",")))
    rows = [r for k, r in enumerate(rows) if k % n == i]
    t0 = time.time()
    for k, r in enumerate(rows):
        D.cached_features(a.corpus, r, enc, a.features)
        if a.aug_copies and (r["split"] == "train" or (r["split"] == "real" and encoder_split(r) == "train")):
            for c in range(1, a.aug_copies + 1):
                D.cached_aug_features(a.corpus, r, enc, a.features, c)
        if (k + 1) % 250 == 0:
            log(f"shard {i}/{n}: {k + 1}/{len(rows)} utterances, {time.time() - t0:.0f} s")
    log(f"shard {i}/{n}: {len(rows)} utterances cached in {D.feature_dir(a.features, enc)} ({time.time() - t0:.0f} s)")


def _load_wav16k(path):
    from ..corpus.audio import read_wav

    x, sr = read_wav(path)
    if sr != SAMPLE_RATE:
        g = gcd(sr, SAMPLE_RATE)
        x = resample_poly(x, SAMPLE_RATE // g, sr // g).astype(np.float32)
    return x


def _persona_items(a, enc, split):
    rows = [r for r in D.corpus_rows(a.corpus, (split,)) if r["persona"] == a.persona]
    if not rows:
        sys.exit(f"no {split} utterances of persona {a.persona} in {a.corpus}")
    return D.load_items(a.corpus, rows, enc, a.features)


def cmd_export_weights(a):
    from .train import save_weights

    model, obj = load_checkpoint(a.model)
    extra = json.loads(obj["extra"]) if isinstance(obj.get("extra"), str) else {}
    save_weights(a.out, model, obj["step"], {k: v for k, v in extra.items() if isinstance(v, (int, float, str))})
    log(f"{a.out}: {sum(v.numel() for v in model.state_dict().values())} weights, step {obj['step']}")


BUNDLED_WEIGHTS = Path("models/expression.weights.amdb")


def cmd_adapt(a):
    if a.base_onnx is None and Path(a.model) == BUNDLED_WEIGHTS:
        a.base_onnx = Path("models/expression.onnx")  # the bundled pair
    enc = _encoder(a)
    base, obj = load_checkpoint(a.model)
    if base.cfg.feature_dim != enc.feature_dim:
        sys.exit(f"model expects {base.cfg.feature_dim}-wide features, encoder gives {enc.feature_dim}")
    base_sha = weights_sha256(base)
    if a.audio:
        if not a.track:
            sys.exit("--audio needs --track (LiveLink Face CSV or JSONL)")
        f = enc(_load_wav16k(a.audio))
        tr = D.read_track(a.track, csv_fps=a.csv_fps)
        f, tr = D.align(f, tr)
        clips = [(f, tr)]
    else:
        clips = [(it["features"], it["expression"]) for it in _persona_items(a, enc, "adapt")]
    if a.max_seconds:
        clips = D.first_seconds(clips, a.max_seconds)
    version, desc, base_onnx_sha = a.version, a.description, None
    if a.base_onnx:
        bm = onnx_meta(a.base_onnx)
        version = version or bm.get("version")
        desc = desc or bm.get("description", "")
        base_onnx_sha = sha256_file(a.base_onnx)
        diff = check_onnx(base, a.base_onnx)["ort_vs_torch"]
        if diff > 1e-4:
            sys.exit(f"{a.base_onnx} is not an export of {a.model} (max output difference {diff:.2e})")
    ranks = tuple(int(r) for r in a.ranks.split(","))
    model, ref, report = adapt(base, clips, mode=a.mode, ranks=ranks, rank=a.rank, steps=a.steps,
                               time_limit_s=a.time_limit, seed=a.seed, log=log, lip_weight=a.lip_weight,
                               bilabial_weight=a.bilabial_weight, lr=a.lr, skip=molora.frozen_prefixes(a.mode, a.adapt_audio))
    name = a.name or Path(a.out).stem
    meta = make_profile(a.out, model, ref, base_sha, report, encoder_sha=enc.sha256, name=name,
                        model_version=version or "expression-profile", model_meta=checkpoint_meta(obj, desc),
                        base_model_sha256=base_onnx_sha)
    log(f"wrote {a.out} ({Path(a.out).stat().st_size} B): {json.dumps(meta['adaptation'])}; embedded "
        f"expression_model sha256 {meta['expression_model_sha256']}")


def cmd_export(a):
    model, obj = load_checkpoint(a.model)
    meta_extra = checkpoint_meta(obj, a.description)
    if a.profile:
        i, s, pmeta, _ = apply_profile(model, a.profile, merge=True)
        if a.bake_reference:
            # old behaviour: the profile becomes the zero point, the runtime's default zero inputs give this face
            with torch.no_grad():
                model.identity_ref.copy_(i[0]); model.style_ref.copy_(s[0])
            meta_extra["profile"] = pmeta.get("name", "")
            meta_extra["zero_point"] = "profile"
        else:
            # default: same zero points as the base model (= the profile's embedded expression_model)
            meta_extra = profile_model_meta(meta_extra, pmeta.get("name", ""), pmeta.get("base_model_sha256"))
    meta = export_onnx(model, a.out, a.version, meta_extra)
    chk = check_onnx(model, a.out)
    out = {"file": str(a.out), "bytes": Path(a.out).stat().st_size, "sha256": sha256_file(a.out), "meta": meta,
           "check": chk}
    if a.time:
        out["timing"] = time_window(a.out, window_frames=a.window)
    print(json.dumps(out, indent=1))


def cmd_export_step(a):
    model, _ = load_checkpoint(a.model)
    meta = export_step(model, a.out, a.parent)
    chk = check_step(a.out, a.parent, frames=a.frames)
    out = {"file": str(a.out), "bytes": Path(a.out).stat().st_size, "sha256": sha256_file(a.out),
           "parent_sha256": meta["parent_sha256"], "check": chk}
    print(json.dumps(out, indent=1))
    if chk["step_vs_window"] > 1e-5:
        sys.exit(f"step graph differs from the window graph by {chk['step_vs_window']:.2e}")


def cmd_evaluate(a):
    enc = _encoder(a)
    bil, vow = D.phone_sets(a.corpus)
    base, obj = load_checkpoint(a.model)
    test = _persona_items(a, enc, "adapt_test")
    ref_clips = [(it["features"], it["expression"]) for it in _persona_items(a, enc, "adapt")]
    if a.max_seconds:
        ref_clips = D.first_seconds(ref_clips, a.max_seconds)
    ref = np.concatenate([c[1] for c in ref_clips])
    res = {"persona": a.persona, "test_utterances": len(test), "reference_s": len(ref) / 25,
           "model_step": obj["step"]}
    res["pretrained_neutral"] = evaluate_condition(base, test, bil, vow)
    res["pretrained_with_reference"] = evaluate_condition(base, test, bil, vow, reference=ref)
    res["pretrained_oracle_own_track"] = evaluate_condition(base, test, bil, vow, own_reference=True)
    for mode in [m for m in a.modes.split(",") if m]:
        m, _ = load_checkpoint(a.model)
        ranks = tuple(int(r) for r in a.ranks.split(","))
        m, ref2, rep = adapt(m, ref_clips, mode=mode, ranks=ranks, rank=a.rank, steps=a.steps,
                             time_limit_s=a.time_limit, seed=a.seed, log=log, lip_weight=a.lip_weight,
                             bilabial_weight=a.bilabial_weight, lr=a.lr, skip=molora.frozen_prefixes(mode, a.adapt_audio))
        if mode != "full":
            molora.merge_all(m)
        r = evaluate_condition(m, test, bil, vow, reference=ref2)
        r["adaptation"] = rep
        res[f"adapted_{mode}"] = r
        log(f"{mode}: {json.dumps({k: r[k] for k in ('l1', 'l2', 'closure_rate', 'vowel_jaw_ratio')})}")
    if a.profile:
        m, _ = load_checkpoint(a.model)
        i, s, pmeta, _ = apply_profile(m, a.profile)
        preds = [predict(m, it["features"], i, s) for it in test]
        res["profile"] = dict(metrics(preds, test, bil, vow), file=str(a.profile))
    txt = json.dumps(res, indent=1)
    print(txt)
    if a.json:
        Path(a.json).write_text(txt)


def cmd_tables(a):
    st = tables.AdaptSettings(steps=a.steps, time_limit=a.time_limit, rank=a.rank, lip_weight=a.lip_weight,
                              bilabial_weight=a.bilabial_weight, lr=a.lr, adapt_audio=a.adapt_audio, seed=a.seed)
    if a.table == "table":
        abl = dict(kv.split("=", 1) for kv in a.ablation.split(",") if kv) if a.ablation else {}
        res = tables.table(a.model, a.encoder, a.corpus, a.features, a.personas.split(","),
                           [m for m in a.modes.split(",") if m], abl, st, a.json)
        print(json.dumps(res, indent=1))
    elif a.table == "curve":
        tables.curve(a.model, a.encoder, a.corpus, a.features, a.persona, [float(s) for s in a.seconds.split(",")],
                     st, a.json)
    elif a.table == "ranks":
        combos = [tuple(int(x) for x in combo.split(",")) for combo in a.combos.split(";")]
        tables.rank_combinations(a.model, a.encoder, a.corpus, a.features, a.personas.split(","), combos, st, a.json)
    elif a.table == "real" and a.by_source:
        tables.real_by_source(a.model.split(","), a.encoder, a.corpus, a.features, a.json)
    elif a.table == "real":
        res = tables.real(a.model.split(","), a.encoder, a.corpus, a.features, a.json, profile=a.profile,
                          heldout=a.heldout)
        print(json.dumps(res, indent=1))


def cmd_tables_plot(a):
    tables.plot(a.curve, a.ranks, a.out_dir)


def add_tables_parser(sub):
    """`tables {table,curve,ranks,real,plot}` (expression/tables.py): the paper's Tables 1-2 and Fig. 4a/4b."""
    tp = sub.add_parser("tables", help="evaluation in the shape of the paper's Tables 1-2 and Fig. 4a/4b",
                        description=tables.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    tsub = tp.add_subparsers(dest="table", required=True)

    def common(p):
        p.add_argument("--model", required=True)
        p.add_argument("--encoder", type=Path, default=Path("models/speech_encoder.onnx"))
        p.add_argument("--features", type=Path, default=Path("data/features"))
        p.add_argument("--corpus", type=Path, default=Path("data/corpus"))
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--steps", type=int, default=80, help="adaptation steps (fixed, for a fair comparison)")
        p.add_argument("--time-limit", type=float, default=120.0)
        p.add_argument("--rank", type=int, default=8)
        p.add_argument("--lip-weight", type=float, default=1.0)
        p.add_argument("--bilabial-weight", type=float, default=20.0)
        p.add_argument("--lr", type=float, default=None)
        p.add_argument("--adapt-audio", action="store_true",
                       help="low-rank branches on the speech path too (v1.0.0 behaviour; default: not)")
        p.add_argument("--json", required=True)
        p.set_defaults(fn=cmd_tables)

    p = tsub.add_parser("table"); common(p)
    p.add_argument("--personas", default="ps009,ps028,ps001")
    p.add_argument("--modes", default="molora,lora,full")
    p.add_argument("--ablation", default="", help="name=checkpoint,... (MoLoRA-adapted)")
    p = tsub.add_parser("curve"); common(p)
    p.add_argument("--persona", default="ps009")
    p.add_argument("--seconds", default="2.5,5,10,20")
    p = tsub.add_parser("ranks"); common(p)
    p.add_argument("--personas", default="ps009")
    p.add_argument("--combos", default="4;8;16;32;4,8;4,8,16;4,8,16,32")
    p = tsub.add_parser("real"); common(p)
    p.add_argument("--profile", type=Path)
    p.add_argument("--heldout", action="store_true",
                   help="only the prompts held out of the encoder's training (and of --real-train)")
    p.add_argument("--by-source", action="store_true",
                   help="separate figures for held-out reliable, trained-on reliable and ASR-transcribed prompts")
    p = tsub.add_parser("plot")
    p.add_argument("--curve"); p.add_argument("--ranks"); p.add_argument("--out-dir", default="models")
    p.set_defaults(fn=cmd_tables_plot)


def run_tables(argv=None):
    """`python -m adamesh_train.expression.tables ARGS` (the documented form) = `... expression tables ARGS`."""
    main(["tables", *(sys.argv[1:] if argv is None else argv)])


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m adamesh_train.expression", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def common(p, corpus=True):
        p.add_argument("--encoder", type=Path, default=Path("tests/fixtures/models/fixture_speech_encoder.onnx"),
                       help="ONNX speech encoder (runtime contract); its features are cached per utterance")
        p.add_argument("--features", type=Path, default=Path("data/features"))
        if corpus:
            p.add_argument("--corpus", type=Path, default=Path("data/corpus"))
        p.add_argument("--seed", type=int, default=0)

    p = sub.add_parser("cache-features", help="fill the feature cache of an encoder (shardable across processes)")
    common(p)
    p.add_argument("--splits", default="train,val,adapt,adapt_test,test,real")
    p.add_argument("--aug-copies", type=int, default=0)
    p.add_argument("--shard", default="0/1", help="i/n: this process's share")
    p.set_defaults(fn=cmd_cache_features)
    p = sub.add_parser("pretrain", help="pre-train on the neutral personas (train split; val for selection)")
    common(p)
    p.add_argument("--out", type=Path, default=Path("data/checkpoints/expression"))
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--crop", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--width", type=int, default=128)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--audio-layers", type=int, default=2)
    p.add_argument("--decoder-layers", type=int, default=2)
    p.add_argument("--style-layers", type=int, default=2)
    p.add_argument("--band", type=int, default=4)
    p.add_argument("--limit", type=int, default=0, help="use only the first N rows")
    p.add_argument("--val-limit", type=int, default=40)
    p.add_argument("--ckpt-every", type=float, default=180.0, help="seconds between checkpoints")
    p.add_argument("--time-limit", type=float, default=None, help="stop (with a checkpoint) after N seconds")
    p.add_argument("--time-schedule", action="store_true",
                   help="cosine decay by max(step/steps, elapsed/time-limit): a time-limited run ends decayed")
    p.add_argument("--lip-weight", type=float, default=1.0,
                   help="weight of the lip-gap / lip-closing loss on p/b/m frames (0: v1.0.0 loss)")
    p.add_argument("--bilabial-weight", type=float, default=20.0, help="extra weight of p/b/m frames in the gap loss")
    p.add_argument("--vowel-weight", type=float, default=0.0,
                   help="weight of the one-sided vowel-opening term (predicted lip gap short of the truth on vowels)")
    p.add_argument("--aug-copies", type=int, default=0,
                   help="augmented copies of every training utterance's audio (data.feature_aug_config); a crop "
                        "reads the clean or one augmented copy's features at random")
    p.add_argument("--real-train", action="store_true",
                   help="also train on the recorded `real` prompts the encoder trained on (not its held-out fifth)")
    p.add_argument("--init", type=Path, default=None,
                   help="start from these weights (.pt or .amdb; step 0, fresh optimizer), e.g. a new encoder")
    p.add_argument("--no-style", action="store_true", help="ablation: w/o style encoder")
    p.add_argument("--no-identity", action="store_true", help="ablation: w/o identity encoder")
    p.set_defaults(fn=cmd_pretrain)

    def adapt_opts(p):
        p.add_argument("--mode", default="molora", choices=["molora", "lora", "full"])
        p.add_argument("--ranks", default="4,8,16,32")
        p.add_argument("--rank", type=int, default=8, help="rank of single-rank LoRA (--mode lora)")
        p.add_argument("--steps", type=int, default=60,
                       help="adaptation steps (more steps trade lip closure for the reference's style; measured)")
        p.add_argument("--time-limit", type=float, default=60.0, help="seconds of adaptation steps (at most)")
        p.add_argument("--lip-weight", type=float, default=10.0, help="lip term on sealed reference frames (0: off)")
        p.add_argument("--bilabial-weight", type=float, default=300.0, help="extra weight of sealed frames (lip gap)")
        p.add_argument("--lr", type=float, default=None, help="default 2e-3 (full: 1e-4)")
        p.add_argument("--max-seconds", type=float, default=0.0, help="use only the first N s of the reference")
        p.add_argument("--adapt-audio", action="store_true",
                       help="low-rank branches on the speech path too (1.0.0 behaviour; default: speech path frozen)")

    p = sub.add_parser("adapt", help="MoLoRA adaptation on a ~10 s reference -> profile file")
    common(p)
    p.set_defaults(encoder=Path("models/speech_encoder.onnx"))
    p.add_argument("--model", type=Path, default=BUNDLED_WEIGHTS,
                   help="pre-trained weights (default: the bundled ones, checked against models/expression.onnx; "
                        "or a training checkpoint .pt)")
    p.add_argument("--audio", type=Path, help="reference speech (WAV)")
    p.add_argument("--track", type=Path, help="reference face track: LiveLink Face .csv or the runtime's .jsonl")
    p.add_argument("--csv-fps", type=float, default=None)
    p.add_argument("--persona", help="corpus persona (its `adapt` split) instead of --audio/--track")
    p.add_argument("--name", default="")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--base-onnx", type=Path, help="the shipped base expression ONNX (checked against --model); its "
                   "version/description/sha256 go into the embedded expression_model")
    p.add_argument("--version", default="", help="version of the embedded model (default: --base-onnx's)")
    p.add_argument("--description", default="")
    adapt_opts(p)
    p.set_defaults(fn=cmd_adapt)

    p = sub.add_parser("export-weights", help="a checkpoint's weights -> the container `adapt` reads (no pickle)")
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("models/expression.weights.amdb"))
    p.set_defaults(fn=cmd_export_weights)

    p = sub.add_parser("export", help="ONNX in the runtime's streaming form (+ onnxruntime checks)")
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--out", type=Path, default=Path("models/expression.onnx"))
    p.add_argument("--profile", type=Path, help="merge this profile's MoLoRA weights (zero points stay the base "
                   "model's: feed the profile's identity/style; = the profile's embedded expression_model)")
    p.add_argument("--bake-reference", action="store_true",
                   help="with --profile: make the profile the zero point instead (zeros give the profile's face)")
    p.add_argument("--version", default=EXPRESSION_VERSION,
                   help="the model's version (default: the shipped one's)")
    p.add_argument("--description", default="")
    p.add_argument("--time", action="store_true", help="time one runtime window (1 thread)")
    p.add_argument("--window", type=int, default=34)
    p.set_defaults(fn=cmd_export)

    p = sub.add_parser("export-step", help="the step graph (one output frame per call, caches) of the weights "
                       "of a window graph (--parent), with the parent's initializer names (profiles)")
    p.add_argument("--model", type=Path, default=BUNDLED_WEIGHTS)
    p.add_argument("--parent", type=Path, default=Path("models/expression.onnx"))
    p.add_argument("--out", type=Path, default=Path("models/expression.step.onnx"))
    p.add_argument("--frames", type=int, default=120, help="output frames of the step == window check")
    p.set_defaults(fn=cmd_export_step)

    p = sub.add_parser("evaluate", help="held-out sentences of a stylized persona: pre-trained vs adapted")
    common(p)
    p.add_argument("--model", type=Path, required=True)
    p.add_argument("--persona", required=True)
    p.add_argument("--modes", default="molora", help="comma list of adaptation modes to run (molora,lora,full)")
    p.add_argument("--profile", type=Path)
    p.add_argument("--json", type=Path)
    adapt_opts(p)
    p.set_defaults(fn=cmd_evaluate)

    add_tables_parser(sub)
    return ap


def main(argv=None):
    torch_threads(1)
    a = parser().parse_args(argv)
    a.fn(a)


if __name__ == "__main__":
    main()
