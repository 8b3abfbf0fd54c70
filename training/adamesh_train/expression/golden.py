"""Golden fixture of the adaptation, replayed by the Rust adapter (tests/adapt_golden.rs, src/adapt/).

    python -m adamesh_train.expression.golden --out tests/fixtures/adapt_golden

Writes a small random-weight expression adapter (a FIXTURE, not a trained model: width 32, one layer per stack)
and one adaptation of it, run by the toolkit's own `adapt()` with the replay options (explicit initial A, explicit
crop starts, dropout off):
- `model.weights.amdb`: the base weights (`save_weights` container, role expression_weights);
- `model.onnx`: their streaming export (the base the Rust merge starts from);
- `golden.amdb`: the reference (`features` [2T, D], `track` [T, 52]), `init.<layer>.A<i>`, `crop_starts`
  i64 [steps, batch], per-step `loss` / `l1` f32 [steps], the merged weights `merged.<name>` of every adapted
  layer, the profile's `identity` / `style` offsets, and `probe_features` [1, 2P, D] with `probe_blendshapes`
  [1, P, 52]: the toolkit's merged ONNX (`merged_model_bytes`) run on them with the profile's identity/style.
  Meta: the settings (steps, batch, crop, lr, lip_weight, bilabial_weight, ranks).
"""
from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import torch

from ..arkit import INDEX as ARKIT_INDEX
from ..common import ort_session
from . import molora
from .export import export_onnx
from .model import ExpressionAdapter, ExpressionConfig
from .personalize import merged_model_bytes, reference_vectors
from .profile import write_profile
from .train import adapt, save_weights

CONFIG = dict(feature_dim=16, width=32, heads=2, audio_layers=1, decoder_layers=1, style_layers=1, conv_kernel=5,
              band=4, ff_mult=2, identity_dim=16, style_dim=16, dropout=0.1)
SETTINGS = dict(steps=12, batch=4, crop=24, lr=2e-3, lip_weight=10.0, bilabial_weight=300.0)
FRAMES = 80


def fixture_model(seed: int = 0) -> ExpressionAdapter:
    """Random weights with every parameter perturbed (so that gates, conditional norms and the relative bias all
    matter), reference points random too."""
    torch.manual_seed(seed)
    m = ExpressionAdapter(ExpressionConfig(**CONFIG))
    with torch.no_grad():
        for _, p in m.named_parameters():
            p.add_(0.1 * torch.randn_like(p))
        m.identity_ref.copy_(0.1 * torch.randn_like(m.identity_ref))
        m.style_ref.copy_(0.1 * torch.randn_like(m.style_ref))
    return m


def fixture_reference(seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(FRAMES)[:, None]
    track = (0.3 + 0.25 * np.sin(0.2 * t + rng.uniform(0, 6, (1, 52)))).astype(np.float32)
    jaw, close = ARKIT_INDEX["jawOpen"], ARKIT_INDEX["mouthClose"]
    for s in (10, 33, 61):  # sealed frames: mouthClose makes up jawOpen
        track[s: s + 3, close] = 0.2
        track[s: s + 3, jaw] = 0.21
    feats = rng.standard_normal((2 * FRAMES, CONFIG["feature_dim"])).astype(np.float32)
    return feats, np.clip(track, 0, 1).astype(np.float32)


def make(out: Path, seed: int = 0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    base = fixture_model(seed)
    save_weights(out / "model.weights.amdb", base, 0, {"fixture": "random weights (golden test)"})
    export_onnx(copy.deepcopy(base), out / "model.onnx", "fixture")
    feats, track = fixture_reference(seed)
    rng = np.random.default_rng(seed + 1)
    st = SETTINGS
    starts = rng.integers(0, FRAMES - st["crop"] + 1, (st["steps"], st["batch"]))
    skip = molora.frozen_prefixes("molora")
    init_a = {}
    probe = copy.deepcopy(base)
    molora.setup_adaptation(probe, "molora", skip=skip)
    for name, m in molora.adaptable_layers(probe):
        if m.has_lora():
            init_a[name] = [(0.2 * rng.uniform(-1, 1, tuple(a.shape))).astype(np.float32) for a in m.lora_A]
    log = []
    model, ref, report = adapt(copy.deepcopy(base), [(feats, track)], steps=st["steps"], batch=st["batch"],
                               crop=st["crop"], lr=st["lr"], lip_weight=st["lip_weight"],
                               bilabial_weight=st["bilabial_weight"], skip=skip, init_a=init_a,
                               crop_starts=starts.tolist(), dropout=False, step_log=log, log=lambda *_: None,
                               time_limit_s=1e9)
    i, s = reference_vectors(model, ref)
    merged = copy.deepcopy(model).eval()
    molora.merge_all(merged)
    sd = merged.state_dict()
    tensors = {"features": feats, "track": track, "crop_starts": starts.astype(np.int64),
               "loss": np.array([p["loss"] for p in log], np.float32),
               "l1": np.array([p["l1"] for p in log], np.float32),
               "identity": (i[0] - model.identity_ref).numpy(), "style": (s[0] - model.style_ref).numpy()}
    for name, a in init_a.items():
        for k, v in enumerate(a):
            tensors[f"init.{name}.A{k}"] = v
        tensors[f"merged.{name}.weight"] = sd[f"{name}.weight"].numpy().astype(np.float32)
    onnx_bytes = merged_model_bytes(model, "fixture", {"profile": "golden"})
    sess = ort_session(onnx_bytes)
    pf = np.random.default_rng(seed + 2).standard_normal((1, 2 * 40, CONFIG["feature_dim"])).astype(np.float32)
    pb = sess.run(None, {"features": pf, "identity": tensors["identity"][None],
                         "style": tensors["style"][None]})[0]
    tensors["probe_features"], tensors["probe_blendshapes"] = pf, pb.astype(np.float32)
    meta = dict(st, ranks=list(molora.DEFAULT_RANKS), role="adapt_golden", seed=seed,
                note="FIXTURE: random-weight small model; toolkit adapt() with init_a, crop_starts, dropout off")
    write_profile(out / "golden.amdb", tensors, meta)
    return {"losses": tensors["loss"].tolist(), "layers": len(init_a)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("tests/fixtures/adapt_golden"))
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    print(make(a.out, a.seed))


if __name__ == "__main__":
    main()
