"""Metrics on held-out sentences: L1 / L2 on the 52 weights, lip closure on p/b/m frames, mouth opening on vowels.

- Lip gap = max(jawOpen - mouthClose, 0): the corpus seals the lips on p/b/m with mouthClose == jawOpen (gap 0).
  `closure_rate`: fraction of p/b/m frames with a predicted gap < 0.05; `pbm_gap`: mean predicted gap there.
- Vowels: `vowel_jaw_pred` / `vowel_jaw_gt`: mean jawOpen on vowel frames, `vowel_jaw_mae`, and their ratio.
"""
from __future__ import annotations

import numpy as np
import torch

from ..arkit import INDEX

JAW, CLOSE = INDEX["jawOpen"], INDEX["mouthClose"]
CLOSURE_GAP = 0.05


@torch.no_grad()
def predict(model, features, identity, style):
    """Full-sequence prediction with absolute identity/style vectors (same numbers as the runtime's windows)."""
    model.eval()
    return model.decode(torch.from_numpy(features)[None], identity, style)[0].numpy()


def metrics(preds, items, bilabial, vowel) -> dict:
    l1 = l2 = n = 0.0
    gaps, jp, jg = [], [], []
    for y, it in zip(preds, items):
        t = it["expression"]
        l1 += float(np.abs(y - t).sum()); l2 += float(((y - t) ** 2).sum()); n += t.size
        fp = it["frame_phone"]
        gap = np.maximum(y[:, JAW] - y[:, CLOSE], 0.0)
        gaps.append(gap[bilabial[fp]])
        v = vowel[fp]
        jp.append(y[v, JAW]); jg.append(t[v, JAW])
    gaps, jp, jg = np.concatenate(gaps), np.concatenate(jp), np.concatenate(jg)
    return {"l1": l1 / n, "l2": l2 / n, "closure_rate": float((gaps < CLOSURE_GAP).mean()) if gaps.size else None,
            "pbm_gap": float(gaps.mean()) if gaps.size else None, "pbm_frames": int(gaps.size),
            "vowel_jaw_pred": float(jp.mean()), "vowel_jaw_gt": float(jg.mean()),
            "vowel_jaw_mae": float(np.abs(jp - jg).mean()), "vowel_jaw_ratio": float(jp.mean() / max(jg.mean(), 1e-6)),
            "vowel_frames": int(jp.size), "utterances": len(items)}


@torch.no_grad()
def evaluate_condition(model, items, bilabial, vowel, reference=None, own_reference=False):
    """reference: [T, 52] track for style/identity (None + own_reference=False: the model's neutral zero points)."""
    model.eval()
    preds = []
    for it in items:
        if own_reference:
            r = torch.from_numpy(it["expression"])[None]
            i, s = model.encode_reference(r, r)
        elif reference is not None:
            r = torch.from_numpy(reference)[None]
            i, s = model.encode_reference(r, r)
        else:
            i, s = model.identity_ref[None], model.style_ref[None]
        preds.append(predict(model, it["features"], i, s))
    return metrics(preds, items, bilabial, vowel)
