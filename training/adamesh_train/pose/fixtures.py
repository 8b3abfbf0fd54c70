"""Random-weight test fixtures of the pose adapter's files for the runtime's plumbing tests (never the default):
tests/fixtures/models/fixture_pose_vq_encoder.onnx, fixture_pose_vq_decoder.onnx, fixture_pose_gpt_step.onnx,
fixture_pose_styles.amdb. Same I/O names, dtypes and metadata keys as the shipped files, tiny sizes
(codebook 16, dz 8, 2 layers x 2 heads x 16, max_context 8, style_dim 8, 4 styles), `fixture=true` in the metadata.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..common import sha256_file
from .export import export_gpt, export_vq
from .gpt import GPTConfig, PoseGPT
from .style import FAMILIES, N_CLUSTERS, RULE, write_db
from .vq import PoseVQ, VQConfig

# what the fixture database's metadata names as its encoder (speech encoder 1.0.0; only metadata, the runtime does
# not check it). The fixture GPT carries no encoder_sha256, so the runtime pairs it with the shipped encoder.
ENCODER_SHA = "ae8dd876eda9e984d2b5b506f1090ef1afb034c0271114b7a372aaa8ed1de13b"

FIX_META = {"fixture": "true", "note": "random weights: plumbing tests only"}


def fixture_models(seed=0):
    torch.manual_seed(seed)
    vq = PoseVQ(VQConfig(w=4, dz=8, codebook_size=16, channels=16), np.zeros(3), np.full(3, 5.0)).eval()
    gpt = PoseGPT(GPTConfig(codebook_size=16, w=4, n_styles=4, style_dim=8, d=32, layers=2, heads=2, max_context=8,
                            frame_dim=16, dropout=0.0)).eval()
    gpt.personas = [f"fx{i}" for i in range(4)]
    return vq, gpt


def make_pose_fixtures(out_dir) -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vq, gpt = fixture_models()
    version = "0.0.0-fixture"
    export_vq(vq, out, version, prefix="fixture_pose", extra=FIX_META)
    # the fixture keeps the sampling it was made with (1.0 / 50), whatever the shipped default is now
    export_gpt(gpt, out / "fixture_pose_gpt_step.onnx", version, vq_sha="fixture",
               extra=FIX_META | {"temperature": 1.0, "top_k": 50},
               encoder_sha="")  # random weights: trained on no encoder, so it pairs with any 256-wide one
    rng = np.random.default_rng(0)
    offsets, cls, vecs, cnts = [0], [], [], []
    for i in range(4):
        c = np.sort(rng.choice(N_CLUSTERS, 6 + i, replace=False)).astype(np.int64)
        cls.append(c)
        vecs.append(rng.standard_normal((len(c), 8)).astype(np.float32))
        cnts.append(rng.integers(1, 5, len(c)).astype(np.int64))
        offsets.append(offsets[-1] + len(c))
    with torch.no_grad():
        emb = gpt.style_embedding(torch.arange(4)).numpy()
    db = {"offsets": np.array(offsets, np.int64), "clusters": np.concatenate(cls), "vectors": np.concatenate(vecs),
          "counts": np.concatenate(cnts), "embeddings": emb.astype(np.float32), "family": np.arange(4, dtype=np.int64),
          "persona": np.arange(4, dtype=np.int64)}
    meta = {"role": "pose_styles", "version": version, "dz": 8, "n_clusters": N_CLUSTERS, "frames_per_code": 4,
            "retrieval_rule": RULE, "entries": "persona", "families": ",".join(FAMILIES), "encoder_sha256": ENCODER_SHA,
            "vq_sha256": "fixture", "style_dim": 8, "personas": ",".join(gpt.personas), **FIX_META}
    write_db(out / "fixture_pose_styles.amdb", db, meta)
    names = ["fixture_pose_vq_encoder.onnx", "fixture_pose_vq_decoder.onnx", "fixture_pose_gpt_step.onnx",
             "fixture_pose_styles.amdb"]
    return {n: {"bytes": (out / n).stat().st_size, "sha256": sha256_file(out / n)} for n in names}
