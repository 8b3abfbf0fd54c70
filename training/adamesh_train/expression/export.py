"""ONNX export in the runtime's streaming form (src/model/contract.rs, role `expression`), and checks."""
from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import onnx
import torch

from ..arkit import ARKIT_NAMES
from ..common import ort_session, time_runs
from .model import ExpressionAdapter, StreamingExport


def export_onnx(model: ExpressionAdapter, path: Path | str, version: str, extra_meta: dict | None = None,
                context: int | None = None) -> dict:
    """Writes the streaming graph: features [1, frames50, D], identity [1, I], style [1, S] -> blendshapes
    [1, frames50 / 2, 52]; `context` defaults to the receptive field (exact window == full-sequence)."""
    model.eval()
    cfg = model.cfg
    wrapper = StreamingExport(model).eval()
    ctx = cfg.receptive_field() if context is None else context
    f = torch.randn(1, 2 * (ctx + 2), cfg.feature_dim)
    i = torch.zeros(1, cfg.identity_dim)
    s = torch.zeros(1, cfg.style_dim)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(wrapper, (f, i, s), str(path), input_names=["features", "identity", "style"],
                      output_names=["blendshapes"],
                      dynamic_axes={"features": {1: "frames"}, "blendshapes": {1: "out_frames"}},
                      opset_version=17, dynamo=False)
    meta = {"role": "expression", "version": version, "frame_rate": 25, "input_rate": 50,
            "feature_dim": cfg.feature_dim, "context": ctx, "lookahead": 0,
            "output_names": ",".join(ARKIT_NAMES), "receptive_field_frames": cfg.receptive_field(),
            "identity_dim": cfg.identity_dim, "style_dim": cfg.style_dim}
    meta.update(extra_meta or {})
    m = onnx.load(str(path))
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, str(v)
    # Static widths of the conditioning inputs (the runtime requires them).
    for inp in m.graph.input:
        if inp.name in ("identity", "style"):
            d = inp.type.tensor_type.shape.dim
            d[0].dim_value = 1
            d[1].dim_value = cfg.identity_dim if inp.name == "identity" else cfg.style_dim
    onnx.checker.check_model(m)
    onnx.save(m, str(path))
    return meta


def checkpoint_meta(obj: dict, description: str = "") -> dict:
    """Metadata entries of an exported model taken from its training checkpoint."""
    extra = json.loads(obj["extra"])
    return {"description": description or "AdaMesh expression adapter (streaming)",
            "encoder_sha256": extra.get("encoder_sha256", ""), "training_step": obj["step"]}


def onnx_meta(path) -> dict:
    m = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in m.metadata_props}


def export_onnx_bytes(model: ExpressionAdapter, version: str, extra_meta: dict | None = None) -> bytes:
    """export_onnx into a temporary file, returned as bytes (deterministic for the same weights and metadata)."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.onnx"
        export_onnx(model, p, version, extra_meta)
        return p.read_bytes()


def check_onnx(model: ExpressionAdapter, path, frames=100, seed=0) -> dict:
    """Max |onnxruntime - torch| on random features and conditioning, and the runtime-window agreement."""
    rng = np.random.default_rng(seed)
    cfg = model.cfg
    f = rng.standard_normal((1, 2 * frames, cfg.feature_dim)).astype(np.float32)
    i = (0.1 * rng.standard_normal((1, cfg.identity_dim))).astype(np.float32)
    s = (0.1 * rng.standard_normal((1, cfg.style_dim))).astype(np.float32)
    sess = path if not isinstance(path, (str, Path)) else ort_session(path)
    y = sess.run(None, {"features": f, "identity": i, "style": s})[0]
    with torch.no_grad():
        yt = StreamingExport(model).eval()(torch.from_numpy(f), torch.from_numpy(i), torch.from_numpy(s)).numpy()
    win = streaming_windows(sess, f, i, s, int(sess.get_modelmeta().custom_metadata_map["context"]), step=2)
    n = win.shape[0]
    return {"ort_vs_torch": float(np.abs(y - yt).max()), "window_vs_full": float(np.abs(win - y[0, :n]).max()),
            "frames": frames}


def streaming_windows(sess, f, i, s, context, step=1):
    """The runtime's windowing (src/pipeline/expression.rs, lookahead 0): for each `step` new output frames run the
    model on [first - context, last] and keep the last `step` outputs."""
    total = f.shape[1] // 2
    out = []
    for first in range(0, total - step + 1, step):
        last = first + step - 1
        w0 = max(0, first - context)
        y = sess.run(None, {"features": f[:, 2 * w0: 2 * (last + 1)], "identity": i, "style": s})[0][0]
        out.append(y[first - w0: first - w0 + step])
    return np.concatenate(out)


def time_window(path, window_frames=34, runs=200) -> dict:
    """Median / p90 ms of one runtime call on `window_frames` output frames (1 thread)."""
    sess = ort_session(path)
    meta = sess.get_modelmeta().custom_metadata_map
    d, idim, sdim = int(meta["feature_dim"]), int(meta["identity_dim"]), int(meta["style_dim"])
    feed = {"features": np.random.default_rng(0).standard_normal((1, 2 * window_frames, d)).astype(np.float32),
            "identity": np.zeros((1, idim), np.float32), "style": np.zeros((1, sdim), np.float32)}
    ts = time_runs(sess, feed, runs, warmup=10)
    return {"window_frames": window_frames, "median_ms": float(np.median(ts)), "p90_ms": float(np.percentile(ts, 90)),
            "min_ms": float(ts.min()), "core_share_at_25hz": float(np.median(ts) * 25 / 1000)}
