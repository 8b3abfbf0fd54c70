"""Profiles from an adapted model, and applying a profile to the base model (Alg. 1, step 3)."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from . import molora
from .model import ExpressionAdapter
from .profile import read_profile, write_profile


def weights_sha256(model: ExpressionAdapter) -> str:
    """Hash of the base weights (branch-free parameters and buffers, sorted by name)."""
    h = hashlib.sha256()
    for k, v in sorted(model.state_dict().items()):
        if ".lora_" in k:
            continue
        h.update(k.encode())
        h.update(v.detach().cpu().numpy().astype("<f4").tobytes())
    return h.hexdigest()


@torch.no_grad()
def reference_vectors(model: ExpressionAdapter, track: np.ndarray):
    model.eval()
    t = torch.from_numpy(np.ascontiguousarray(track, np.float32))[None]
    i, s = model.encode_reference(t, t)
    return i, s


def make_profile(path, adapted: ExpressionAdapter, track: np.ndarray, base_sha: str, report: dict,
                 encoder_sha: str | None = None, name: str = "") -> dict:
    i, s = reference_vectors(adapted, track)
    tensors = {"identity": (i[0] - adapted.identity_ref).numpy(), "style": (s[0] - adapted.style_ref).numpy(),
               "style_sequence": np.asarray(track, np.float32)}
    if report["mode"] == "full":
        for k, v in adapted.state_dict().items():
            tensors[f"weights.{k}"] = v.numpy()
    else:
        for k, v in molora.lora_tensors(adapted).items():
            tensors[k] = v.numpy()
    meta = {"name": name, "base_weights_sha256": base_sha, "encoder_sha256": encoder_sha,
            "adaptation": report, "identity_dim": int(i.shape[1]), "style_dim": int(s.shape[1]),
            "fps": 25, "inputs": "identity/style are offsets from the base model's zero points"}
    write_profile(path, tensors, meta)
    return meta


def apply_profile(base: ExpressionAdapter, path, merge=True, check_base=True):
    """Loads a profile into `base` (in place): MoLoRA branches (merged by default) or full weights. Returns
    (identity [1, I], style [1, S]) absolute vectors and the profile meta."""
    tensors, meta = read_profile(path)
    if check_base and meta.get("base_weights_sha256") not in (None, weights_sha256(base)):
        raise ValueError(f"{path}: made for base weights {meta['base_weights_sha256'][:12]}, "
                         f"this model is {weights_sha256(base)[:12]}")
    lora = {k: torch.from_numpy(v) for k, v in tensors.items() if ".lora." in k}
    full = {k[len("weights."):]: torch.from_numpy(v) for k, v in tensors.items() if k.startswith("weights.")}
    if full:
        base.load_state_dict(full)
    elif lora:
        molora.load_lora_tensors(base, lora)
        if merge:
            molora.merge_all(base)
    i = torch.from_numpy(tensors["identity"])[None] + base.identity_ref
    s = torch.from_numpy(tensors["style"])[None] + base.style_ref
    return i, s, meta, tensors
