"""PyTorch baseline of the MoLoRA adaptation step, with the toolkit's own modules (random weights).

Two variants, each at torch.set_num_threads(1) and (2):
- "toolkit": exactly the loop body of train.adapt() (mode molora, skip = the audio path): the full model forward
  (audio path included, the reference expanded to batch 8 as adapt() does), expression_loss with the lip term,
  dropout on (model.train()), backward, Adam.
- "matched": the workload the Rust candidates run: frozen audio-path activations precomputed, style + identity
  encoders on the reference once (batch 1), cond + decoder + head on batch 8 x 48, L1 loss, no dropout.

Prints one JSON line per (variant, threads). Usage: .venv/bin/python tools/adapt-bench/torch_bench.py [steps]
"""
from __future__ import annotations

import json
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from adamesh_train.expression import molora
from adamesh_train.expression.model import ExpressionAdapter, ExpressionConfig
from adamesh_train.expression.train import expression_loss, sealed_mask

REF, BATCH, CROP = 250, 8, 48


def build():
    torch.manual_seed(0)
    cfg = ExpressionConfig()
    model = ExpressionAdapter(cfg)
    params = molora.setup_adaptation(model, "molora", skip=molora.frozen_prefixes("molora"))
    opt = torch.optim.Adam(params, lr=2e-3)
    return cfg, model, params, opt


def run(variant: str, threads: int, steps: int, warmup: int = 5) -> dict:
    torch.set_num_threads(threads)
    cfg, model, params, opt = build()
    g = torch.Generator().manual_seed(1)
    ref = torch.rand(1, REF, 52, generator=g)
    feats = torch.randn(BATCH, 2 * CROP, cfg.feature_dim, generator=g)
    y = torch.rand(BATCH, CROP, 52, generator=g)
    if variant == "toolkit":
        model.train()
        r = ref.expand(BATCH, -1, -1)

        def step():
            loss, parts = expression_loss(model(feats, r, r), y, bilabial=sealed_mask(y), lip_weight=1.0,
                                          bilabial_weight=20.0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return parts["l1"]
    else:
        model.eval()
        with torch.no_grad():  # frozen audio path: its activations do not change during adaptation
            x = model.in_norm(model.down(feats.transpose(1, 2)).transpose(1, 2))
            for layer in model.audio:
                x = layer(x)
        audio = x.detach()

        def step():
            i, s = model.encode_reference(ref, ref)
            h = audio + model.cond(torch.cat([i, s], dim=-1)).unsqueeze(1)
            for layer in model.decoder:
                h = layer(h)
            loss = F.l1_loss(torch.sigmoid(model.head(h)), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            return loss.item()

    losses = [step() for _ in range(warmup)]
    ms = []
    for _ in range(steps):
        t = time.perf_counter()
        losses.append(step())
        ms.append((time.perf_counter() - t) * 1e3)
    q = statistics.quantiles(ms, n=10)
    return {"candidate": f"pytorch-{variant}", "kind": "timing", "threads": threads, "steps": steps,
            "median_ms": round(statistics.median(ms), 3), "p10_ms": round(q[0], 3), "p90_ms": round(q[-1], 3),
            "trainable_parameters": sum(p.numel() for p in params), "loss_first": losses[0],
            "loss_last": losses[-1], "torch": torch.__version__}


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    for variant in ("matched", "toolkit"):
        for threads in (1, 2):
            print(json.dumps(run(variant, threads, steps)), flush=True)


if __name__ == "__main__":
    main()
