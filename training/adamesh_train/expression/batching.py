"""Would batching sessions raise `adamesh serve`'s capacity? The expression model's cost per window at batch 1 vs
batch B, in ONNX Runtime on one thread, the way the server would run it (issue 15).

    python -m adamesh_train.expression.batching --batches 1,2,4,8 --json docs/bench/serve-batching.json

The shipped `models/expression.onnx` has a fixed batch of 1, so the bundled weights are exported here again with
a dynamic batch axis (same graph otherwise; checked against the shipped file at batch 1) into a temporary file.
Each batch size runs the live window (`context` + 2 frames at 25 fps, i.e. twice that at 50 Hz of features) with
distinct random features per row. Printed: ms per call and per window (= per session step), and the share of a
session's step this would save (the expression model is ~2.3 ms of a ~7 ms step live, README's latency table).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import torch

from ..common import ort_session
from .model import StreamingExport
from .train import load_checkpoint


def export_batched(weights: Path, out: Path) -> int:
    """The bundled weights as an ONNX with dynamic batch; returns the window (feature frames) to time."""
    model, _ = load_checkpoint(weights)
    model.eval()
    cfg = model.cfg
    wrapper = StreamingExport(model).eval()
    ctx = cfg.receptive_field()
    frames = 2 * (ctx + 2)  # context + one 40 ms step + 40 ms of lookahead, at 50 Hz (the live window)
    f = torch.randn(2, frames, cfg.feature_dim)
    i = torch.zeros(2, cfg.identity_dim)
    s = torch.zeros(2, cfg.style_dim)
    torch.onnx.export(wrapper, (f, i, s), str(out), input_names=["features", "identity", "style"],
                      output_names=["blendshapes"],
                      dynamic_axes={"features": {0: "batch", 1: "frames"}, "identity": {0: "batch"},
                                    "style": {0: "batch"}, "blendshapes": {0: "batch", 1: "out_frames"}},
                      opset_version=17, dynamo=False)
    onnx.checker.check_model(onnx.load(str(out)))
    return frames


def time_batch(sess, b: int, frames: int, dim: int, idim: int, sdim: int, runs: int) -> float:
    rng = np.random.default_rng(b)
    feed = {"features": rng.standard_normal((b, frames, dim)).astype(np.float32),
            "identity": np.zeros((b, idim), np.float32), "style": np.zeros((b, sdim), np.float32)}
    for _ in range(5):
        sess.run(None, feed)
    t = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, feed)
        t.append(time.perf_counter() - t0)
    return float(np.median(t) * 1e3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m adamesh_train.expression.batching", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=Path("models"))
    ap.add_argument("--batches", default="1,2,4,8")
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "expression.batched.onnx"
        frames = export_batched(a.models / "expression.weights.amdb", path)
        sess = ort_session(str(path))
        shipped = ort_session(str(a.models / "expression.onnx"))
        dims = {i.name: i.shape for i in shipped.get_inputs()}
        dim, idim, sdim = dims["features"][2], dims["identity"][1], dims["style"][1]
        x = np.random.default_rng(0).standard_normal((1, frames, dim)).astype(np.float32)
        z = {"features": x, "identity": np.zeros((1, idim), np.float32), "style": np.zeros((1, sdim), np.float32)}
        diff = float(np.abs(sess.run(None, z)[0] - shipped.run(None, z)[0]).max())
        if diff > 1e-4:
            raise SystemExit(f"the dynamic-batch export differs from models/expression.onnx by {diff:.2e}")
        rows = []
        shipped_ms = time_batch(shipped, 1, frames, dim, idim, sdim, a.runs)
        for b in [int(v) for v in a.batches.split(",") if v]:
            ms = time_batch(sess, b, frames, dim, idim, sdim, a.runs)
            rows.append({"batch": b, "ms_per_call": round(ms, 3), "ms_per_window": round(ms / b, 3)})
            print(f"batch {b}: {ms:.3f} ms per call, {ms / b:.3f} ms per window")
    base = rows[0]["ms_per_window"]
    for r in rows:
        r["saving_vs_batch1"] = round(1 - r["ms_per_window"] / base, 3)
    res = {"window_feature_frames": frames, "export_vs_shipped_max_abs": diff,
           "shipped_batch1_ms": round(shipped_ms, 3), "rows": rows,
           "note": "one ONNX Runtime thread (as the server's inference threads), median of --runs calls"}
    print(json.dumps(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
