"""python -m adamesh_train.pose <train-vq|train-gpt|build-db|export|evaluate|evaluate-onnx|sampling-sweep|set-sampling|
                                 golden|fixtures|...> [options]

    train-vq   --corpus data/corpus --out data/checkpoints/pose_vq [--codebook 256 --w 4 --dz 32 --steps 3000]
    train-gpt  --vq data/checkpoints/pose_vq/best.pt --out data/checkpoints/pose_gpt [--variant full|mel_only|regress]
    build-db   --vq ... --gpt ... --out models/pose_styles.amdb [--entries persona|sequence]
    export     --vq ... --gpt ... --out models
    evaluate   --vq ... --gpt ... --db models/pose_styles.amdb --out models/pose.eval.json [--plots models]
    evaluate-onnx   --seeds 0,1,2,3 [--temperature T --top-k K --rules pose_descriptor,...]  (shipped files only)
    sampling-sweep  --split adapt_test|test --seeds ... --configs T:K,... --json FILE  (FID etc. per sampling)
    set-sampling    --temperature T --top-k K --version V  (rewrite the GPT's sampling metadata, weights kept)
    golden     --out tests/fixtures/golden [--models models]
    fixtures   --out tests/fixtures/models
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..common import log
from ..versions import POSE_GPT_VERSION, POSE_STYLES_VERSION, POSE_VQ_VERSION


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("train-vq")
    a.add_argument("--corpus", default="data/corpus")
    a.add_argument("--features", default="data/features")
    a.add_argument("--out", default="data/checkpoints/pose_vq")
    a.add_argument("--codebook", type=int, default=256)
    a.add_argument("--w", type=int, default=4)
    a.add_argument("--dz", type=int, default=32)
    a.add_argument("--steps", type=int, default=3000)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--time-limit", type=float, default=None)
    a.add_argument("--a-vel", type=float, default=2.0)
    a.add_argument("--a-acc", type=float, default=2.0)
    g = sub.add_parser("train-gpt")
    g.add_argument("--corpus", default="data/corpus")
    g.add_argument("--features", default="data/features")
    g.add_argument("--vq", default="data/checkpoints/pose_vq/best.pt")
    g.add_argument("--out", default="data/checkpoints/pose_gpt")
    g.add_argument("--variant", default="full", choices=["full", "mel_only", "regress"])
    g.add_argument("--steps", type=int, default=4000)
    g.add_argument("--d", type=int, default=256)
    g.add_argument("--layers", type=int, default=4)
    g.add_argument("--heads", type=int, default=4)
    g.add_argument("--dropout", type=float, default=0.3)
    g.add_argument("--code-dropout", type=float, default=0.15)
    g.add_argument("--weight-decay", type=float, default=0.1)
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--time-limit", type=float, default=None)
    g.add_argument("--style-input", default="onehot", choices=["onehot", "descriptor"],
                   help="the style MLP's input: one-hot of the persona (2.0.0) or its pose descriptor (3.0.0)")
    g.add_argument("--style-noise", type=float, default=0.0,
                   help="std of the Gaussian noise on the normalised descriptor while training")
    b = sub.add_parser("build-db")
    b.add_argument("--corpus", default="data/corpus")
    b.add_argument("--features", default="data/features")
    b.add_argument("--vq", default="data/checkpoints/pose_vq/best.pt")
    b.add_argument("--gpt", default="data/checkpoints/pose_gpt/best.pt")
    b.add_argument("--out", default="models/pose_styles.amdb")
    b.add_argument("--entries", default="persona", choices=["persona", "sequence"])
    b.add_argument("--version", default=POSE_STYLES_VERSION,
                   help="the database's version (default: the shipped one's)")
    b.add_argument("--rule", default="pose_descriptor", choices=["pose_descriptor", "matrix+dynamics"],
                   help="the retrieval rule stored with the database (pose/style.py)")
    b.add_argument("--w-mean", type=float, default=0.0, help="rule pose_descriptor: weight of the mean-pose term")
    b.add_argument("--w-matrix", type=float, default=1.0,
                   help="rule pose_descriptor: weight of the median-scaled style-matrix (eq. 3) term within the family "
                        "(shipped 3.0.0: 1)")
    e = sub.add_parser("export")
    e.add_argument("--vq", default="data/checkpoints/pose_vq/best.pt")
    e.add_argument("--gpt", default="data/checkpoints/pose_gpt/best.pt")
    e.add_argument("--out", default="models")
    e.add_argument("--version", default=POSE_GPT_VERSION, help="pose_gpt_step.onnx's version (default: the shipped one's)")
    e.add_argument("--vq-version", default=POSE_VQ_VERSION,
                   help="the VQ files' version (default: the shipped ones'); not used with --gpt-only")
    v = sub.add_parser("evaluate")
    v.add_argument("--corpus", default="data/corpus")
    v.add_argument("--features", default="data/features")
    v.add_argument("--models", default="models")
    v.add_argument("--vq", default="data/checkpoints/pose_vq/best.pt")
    v.add_argument("--gpt", default="data/checkpoints/pose_gpt/best.pt")
    v.add_argument("--gpt-mel", default="data/checkpoints/pose_gpt_mel/best.pt")
    v.add_argument("--gpt-regress", default="data/checkpoints/pose_gpt_regress/best.pt")
    v.add_argument("--gpt-extra", default=None, help="another full GPT checkpoint to report as an extra row")
    v.add_argument("--out", default="models/pose.eval.json")
    v.add_argument("--plots", default="models")
    v.add_argument("--seed", type=int, default=0)
    o = sub.add_parser("golden")
    o.add_argument("--out", default="tests/fixtures/golden")
    o.add_argument("--models", default="models")
    o.add_argument("--corpus", default="data/corpus")
    f = sub.add_parser("fixtures")
    f.add_argument("--out", default="tests/fixtures/models")
    u = sub.add_parser("upgrade-db", help="database 1.1.0 (dynamics) from a 1.0.0 file and the VQ encoder ONNX")
    u.add_argument("--from-db", default="models/pose_styles.amdb")
    u.add_argument("--vq-onnx", default="models/pose_vq_encoder.onnx")
    u.add_argument("--corpus", default="data/corpus")
    u.add_argument("--features", default="data/features")
    u.add_argument("--out", default="models/pose_styles.amdb")
    u.add_argument("--version", default=POSE_STYLES_VERSION,
                   help="the new database's version (default: the shipped one's; its format is 1.1.0's)")
    eo = sub.add_parser("evaluate-onnx", help="Tables 1/3 metrics from the shipped ONNX files (evaluate_onnx.py)")
    eo.add_argument("--models", default="models")
    eo.add_argument("--corpus", default="data/corpus")
    eo.add_argument("--features", default="data/features")
    eo.add_argument("--seed", type=int, default=0)
    eo.add_argument("--seeds", default="", help="comma list: run each seed and write mean / std / runs (e.g. 0,1,2,3)")
    eo.add_argument("--json", default="models/pose.eval_onnx.json")
    eo.add_argument("--temperature", type=float, default=None, help="override the GPT metadata's temperature")
    eo.add_argument("--top-k", type=int, default=None, help="override the GPT metadata's top_k (0 = all codes)")
    eo.add_argument("--rules", default="", help="comma list of retrieval rules to run (default: all)")
    eo.add_argument("--descriptor-weights", default="",
                    help="W_MEAN:W_MATRIX: override the database's within-family weights of rule pose_descriptor")
    sw = sub.add_parser("sampling-sweep", help="FID / LSD / Div / bias per GPT sampling (evaluate_onnx.sampling_sweep)")
    sw.add_argument("--models", default="models")
    sw.add_argument("--corpus", default="data/corpus")
    sw.add_argument("--features", default="data/features")
    sw.add_argument("--configs", default="1.0:50,0.85:0", help="comma list of temperature:top_k (top_k 0 = all codes)")
    sw.add_argument("--seeds", default="10,11,12,13,14,15")
    sw.add_argument("--split", default="adapt_test", choices=["adapt_test", "test"])
    sw.add_argument("--json", default="")
    sw.add_argument("--descriptor-weights", default="",
                    help="W_MEAN:W_MATRIX: override the database's within-family weights of rule pose_descriptor")
    ss = sub.add_parser("set-sampling", help="rewrite the Pose GPT's sampling metadata (export.set_sampling)")
    ss.add_argument("--gpt", default="models/pose_gpt_step.onnx")
    ss.add_argument("--temperature", type=float, required=True)
    ss.add_argument("--top-k", type=int, required=True, help="0 = all codes")
    ss.add_argument("--version", required=True)
    ss.add_argument("--selected-by", default="python -m adamesh_train.pose sampling-sweep (models/pose.md)")
    cv = sub.add_parser("curves", help="yaw / pitch over time against ground truth, new vs old bundle")
    cv.add_argument("--models", default="models")
    cv.add_argument("--old-models", required=True, help="a models folder with the previous pose files")
    cv.add_argument("--corpus", default="data/corpus")
    cv.add_argument("--features", default="data/features")
    cv.add_argument("--personas", default="ps026,ps003")
    cv.add_argument("--seed", type=int, default=0)
    cv.add_argument("--out", default="models/pose_yaw_pitch_curves.png")
    ts = sub.add_parser("tsne", help="Fig. 4d: t-SNE of the style database (evaluate_onnx.tsne_plot)")
    ts.add_argument("--models", default="models")
    ts.add_argument("--seed", type=int, default=0)
    ts.add_argument("--out", default="models/pose_style_tsne.png")
    r = sub.add_parser("retrieval-study", help="family accuracy of pose-style descriptors (retrieval_study.py)")
    r.add_argument("--corpus", default="data/corpus")
    r.add_argument("--features", default="data/features")
    r.add_argument("--vq-onnx", default="models/pose_vq_encoder.onnx")
    r.add_argument("--variants", default="paper,centred,centred_dyn,global_dyn")
    r.add_argument("--json", default="")
    vo = sub.add_parser("vq-from-onnx", help="recover the VQ checkpoint from the shipped VQ ONNX files (checked)")
    vo.add_argument("--encoder-onnx", default="models/pose_vq_encoder.onnx")
    vo.add_argument("--decoder-onnx", default="models/pose_vq_decoder.onnx")
    vo.add_argument("--out", default="data/checkpoints/pose_vq/best.pt")
    e.add_argument("--gpt-only", action="store_true",
                   help="export only pose_gpt_step.onnx (the shipped VQ files stay as they are)")
    return ap


def main(argv=None):
    a_ = parser().parse_args(argv)

    # The subcommands' modules are imported when chosen: they load torch / onnx, which `--help` does not need.
    if a_.cmd == "train-vq":
        from .data import load_items
        from .vq import VQConfig, train_vq
        tr = load_items(a_.corpus, ["train"], a_.w, a_.features, log=log)
        va = load_items(a_.corpus, ["val"], a_.w, a_.features, log=log)
        log(f"train {len(tr)} val {len(va)}")
        cfg = VQConfig(w=a_.w, dz=a_.dz, codebook_size=a_.codebook, a_vel=a_.a_vel, a_acc=a_.a_acc)
        _, ev = train_vq(tr, va, cfg, Path(a_.out), steps=a_.steps, seed=a_.seed, time_limit=a_.time_limit)
        log(f"final val {ev}")
    elif a_.cmd == "train-gpt":
        from .gpt import train_gpt_on_corpus
        train_gpt_on_corpus(a_.corpus, a_.features, a_.vq, a_.out, variant=a_.variant, steps=a_.steps, d=a_.d,
                            layers=a_.layers, heads=a_.heads, dropout=a_.dropout, code_dropout=a_.code_dropout,
                            weight_decay=a_.weight_decay, seed=a_.seed, time_limit=a_.time_limit,
                            style_input=a_.style_input, style_noise=a_.style_noise)
    elif a_.cmd == "build-db":
        from .style import build_db_file
        build_db_file(a_.corpus, a_.features, a_.vq, a_.gpt, a_.out, entries=a_.entries, version=a_.version,
                      descriptor_weights=(a_.w_mean, a_.w_matrix) if a_.rule == "pose_descriptor" else None)
    elif a_.cmd == "export":
        from .export import export_all, export_gpt_only
        if a_.gpt_only:
            print(json.dumps(export_gpt_only(a_.gpt, Path(a_.out), a_.version), indent=1))
        else:
            print(json.dumps(export_all(a_.vq, a_.gpt, Path(a_.out), a_.version, a_.vq_version), indent=1))
    elif a_.cmd == "vq-from-onnx":
        from .vq import recover_vq_checkpoint
        print(json.dumps(recover_vq_checkpoint(a_.encoder_onnx, a_.decoder_onnx, a_.out), indent=1))
    elif a_.cmd == "evaluate":
        from .evaluate import evaluate_models
        evaluate_models(a_.corpus, a_.features, a_.vq, a_.gpt, a_.gpt_mel, a_.gpt_regress, a_.out,
                        plots_dir=a_.plots, seed=a_.seed, gpt_extra=a_.gpt_extra)
    elif a_.cmd == "golden":
        from .golden import make_golden
        print(json.dumps(make_golden(Path(a_.out), Path(a_.models), Path(a_.corpus)), indent=1))
    elif a_.cmd == "upgrade-db":
        from .style import upgrade_db
        upgrade_db(a_.from_db, a_.vq_onnx, a_.corpus, a_.features, a_.out, version=a_.version)
    elif a_.cmd == "evaluate-onnx":
        from .evaluate_onnx import evaluate_seeds, evaluate_shipped, parse_descriptor_weights
        kw = {"temperature": a_.temperature, "top_k": a_.top_k, "rules": [r for r in a_.rules.split(",") if r] or None}
        if a_.descriptor_weights:
            kw["descriptor_weights"] = parse_descriptor_weights(a_.descriptor_weights)
        if a_.seeds:
            evaluate_seeds(a_.models, a_.corpus, a_.features, [int(s) for s in a_.seeds.split(",")], json_out=a_.json,
                           **kw)
        else:
            evaluate_shipped(a_.models, a_.corpus, a_.features, seed=a_.seed, json_out=a_.json, **kw)
    elif a_.cmd == "sampling-sweep":
        from .evaluate_onnx import parse_descriptor_weights, parse_sampling_configs, sampling_sweep
        cfgs = parse_sampling_configs(a_.configs)
        sampling_sweep(a_.models, a_.corpus, a_.features, cfgs, [int(s) for s in a_.seeds.split(",")], split=a_.split,
                       json_out=a_.json or None,
                       descriptor_weights=parse_descriptor_weights(a_.descriptor_weights) if a_.descriptor_weights
                       else None)
    elif a_.cmd == "set-sampling":
        from .export import set_sampling
        print(json.dumps(set_sampling(a_.gpt, a_.temperature, a_.top_k, a_.version, a_.selected_by), indent=1))
    elif a_.cmd == "curves":
        from .evaluate_onnx import curves_plot
        print(json.dumps(curves_plot(a_.models, a_.old_models, a_.corpus, a_.features, a_.personas.split(","),
                                     a_.out, seed=a_.seed), indent=1))
    elif a_.cmd == "tsne":
        from .evaluate_onnx import tsne_plot
        tsne_plot(a_.models, a_.out, seed=a_.seed)
    elif a_.cmd == "retrieval-study":
        from .retrieval_study import study
        study(a_.corpus, a_.features, a_.vq_onnx, a_.variants, json_out=a_.json or None)
    elif a_.cmd == "fixtures":
        from .fixtures import make_pose_fixtures
        print(json.dumps(make_pose_fixtures(Path(a_.out)), indent=1))

if __name__ == "__main__":
    main(sys.argv[1:])
