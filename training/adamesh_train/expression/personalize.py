"""Profiles from an adapted model, and applying a profile to the base model (Alg. 1, step 3)."""
from __future__ import annotations

import copy
import hashlib

import numpy as np
import torch

from ..common import sha256_bytes
from . import molora
from .export import export_onnx_bytes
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


def profile_model_meta(base_meta: dict, name: str, base_model_sha256: str | None) -> dict:
    """Metadata of a profile's merged ONNX: the base model's entries + `profile` and `base_model_sha256`."""
    return dict(base_meta, profile=name, base_model_sha256=base_model_sha256 or "")


def merged_model_bytes(adapted: ExpressionAdapter, version: str, meta_extra: dict) -> bytes:
    """The per-profile ONNX: a copy of `adapted` with its low-rank branches merged, exported with the base model's
    zero points (identity_ref / style_ref are untouched by adaptation), so the profile's `identity` / `style`
    tensors are its inputs as they are."""
    m = copy.deepcopy(adapted).eval()
    molora.merge_all(m)
    return export_onnx_bytes(m, version, meta_extra)


def make_profile(path, adapted: ExpressionAdapter, track: np.ndarray, base_sha: str, report: dict,
                 encoder_sha: str | None = None, name: str = "", model_version: str | None = None,
                 model_meta: dict | None = None, base_model_sha256: str | None = None) -> dict:
    """Writes the profile. With `model_version` (the base ONNX's version) the merged per-profile ONNX is embedded
    as the u8 tensor `expression_model` (metadata: `model_meta` + profile name + base_model_sha256)."""
    i, s = reference_vectors(adapted, track)
    tensors = {"identity": (i[0] - adapted.identity_ref).numpy(), "style": (s[0] - adapted.style_ref).numpy(),
               "style_sequence": np.asarray(track, np.float32)}
    model_sha = None
    if model_version is not None:
        b = merged_model_bytes(adapted, model_version, profile_model_meta(model_meta or {}, name,
                                                                          base_model_sha256))
        tensors["expression_model"] = np.frombuffer(b, dtype=np.uint8)
        model_sha = sha256_bytes(b)
    if report["mode"] == "full":
        for k, v in adapted.state_dict().items():
            tensors[f"weights.{k}"] = v.numpy()
    else:
        for k, v in molora.lora_tensors(adapted).items():
            tensors[k] = v.numpy()
    meta = {"name": name, "base_weights_sha256": base_sha, "base_model_sha256": base_model_sha256,
            "encoder_sha256": encoder_sha, "expression_model_sha256": model_sha,
            "expression_model_version": model_version,
            "adaptation": report, "identity_dim": int(i.shape[1]), "style_dim": int(s.shape[1]),
            "fps": 25, "inputs": "identity/style are offsets from the base model's zero points; feed them as they "
                                 "are to the base expression ONNX or to the embedded expression_model"}
    write_profile(path, tensors, meta)
    return meta


def apply_profile(base: ExpressionAdapter, path, merge=True, check_base=True):
    """Loads a profile into `base` (in place): MoLoRA branches (merged by default) or full weights. Returns
    (identity [1, I], style [1, S]) absolute vectors and the profile meta."""
    tensors, meta = read_profile(path)
    if check_base and meta.get("base_weights_sha256") not in (None, weights_sha256(base)):
        raise ValueError(f"{path}: made for base weights {meta['base_weights_sha256'][:12]}, "
                         f"this model is {weights_sha256(base)[:12]}")
    lora = {k: torch.from_numpy(v) for k, v in tensors.items() if ".lora." in k and v.dtype == np.float32}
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
