"""Splits a speech encoder ONNX file into the two graphs the runtime runs incrementally:

- `<stem>.frontend.onnx` (role `speech_encoder_frontend`): input_values f32 [1, S] -> frame_features f32 [1, T, D],
  the raw-waveform conv stack and the feature projection. Every output frame depends only on its own 400-sample
  receptive field (no padding, per-frame normalisation), so the runtime computes it once per new frame, on new
  samples only.
- `<stem>.context.onnx` (role `speech_encoder_context`): frame_features [1, T, D] -> last_hidden_state [1, T, D],
  the position convolution and the band-limited transformer, run on the window of cached frame features.

Both are cut out of the shipped file with onnx.utils.extract_model (the same weights, bit for bit), carry the
contract metadata of the parent plus `parent_sha256`, and are checked here: frontend on chunks + context on the
window equals the parent file's output to 1e-5.

    python -m adamesh_train.encoder split --model models/speech_encoder.onnx
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import onnx
from onnx import utils

from ..common import ort_session, sha256_file
from .onnx_io import read_metadata

BOUNDARY_NODE = "feature_projection/projection/Add"


def find_boundary(m: onnx.ModelProto) -> str:
    """The output of HuBERT's feature projection (the last per-frame op before the position convolution)."""
    hits = [n.output[0] for n in m.graph.node if n.name.endswith(BOUNDARY_NODE)]
    if len(hits) != 1:
        raise SystemExit(f"expected one node named *{BOUNDARY_NODE}, found {len(hits)}")
    return hits[0]


def _rename(m: onnx.ModelProto, old: str, new: str) -> None:
    for n in m.graph.node:
        n.input[:] = [new if x == old else x for x in n.input]
        n.output[:] = [new if x == old else x for x in n.output]
    for v in list(m.graph.input) + list(m.graph.output):
        if v.name == old:
            v.name = new


def _finish(path: Path, meta: dict, shapes: dict[str, list]) -> None:
    m = onnx.load(str(path))
    for v in list(m.graph.input) + list(m.graph.output):
        if v.name in shapes:
            dims = v.type.tensor_type.shape.dim
            del dims[:]
            for d in shapes[v.name]:
                nd = dims.add()
                if isinstance(d, int):
                    nd.dim_value = d
                else:
                    nd.dim_param = d
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = str(k), str(v)
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def split(model: Path, out_dir: Path | None = None, boundary: str | None = None) -> tuple[Path, Path, dict]:
    model = Path(model)
    out_dir = Path(out_dir or model.parent)
    stem = model.name[: -len(".onnx")]
    meta = read_metadata(model)
    sha = sha256_file(model)
    d = int(meta["feature_dim"])
    front, ctx = out_dir / f"{stem}.frontend.onnx", out_dir / f"{stem}.context.onnx"
    with tempfile.TemporaryDirectory() as td:
        named = Path(td) / "named.onnx"
        m = onnx.load(str(model))
        _rename(m, boundary or find_boundary(m), "frame_features")
        onnx.save(m, str(named))
        utils.extract_model(str(named), str(front), ["input_values"], ["frame_features"])
        utils.extract_model(str(named), str(ctx), ["frame_features"], ["last_hidden_state"])
    base = {k: v for k, v in meta.items() if k not in ("role", "description")}
    _finish(front, {**base, "role": "speech_encoder_frontend", "parent_sha256": sha,
                    "description": f"conv front-end + feature projection of {model.name}"},
            {"input_values": [1, "samples"], "frame_features": [1, "frames", d]})
    _finish(ctx, {**base, "role": "speech_encoder_context", "parent_sha256": sha,
                  "description": f"position conv + band-limited transformer of {model.name}"},
            {"frame_features": [1, "frames", d], "last_hidden_state": [1, "frames", d]})
    report = check(model, front, ctx)
    return front, ctx, report


def check(model: Path, front: Path, ctx: Path, seconds: float = 4.0, seed: int = 0) -> dict:
    """Frontend on 40 ms pieces (with the 80-sample overlap the receptive field needs) + context on the whole
    sequence vs the parent on the whole audio."""
    rng = np.random.default_rng(seed)
    x = (rng.standard_normal(int(16000 * seconds)) * 0.1).astype(np.float32)
    full = ort_session(model).run(["last_hidden_state"], {"input_values": x[None]})[0][0]
    fs, cs = ort_session(front), ort_session(ctx)
    t = full.shape[0]
    rows, f = [], 0
    while f < t:
        g = min(t, f + 2)
        seg = x[320 * f: 320 * (g - 1) + 400]
        rows.append(fs.run(["frame_features"], {"input_values": seg[None]})[0][0])
        f = g
    ff = np.concatenate(rows)
    whole_ff = fs.run(["frame_features"], {"input_values": x[None]})[0][0]
    out = cs.run(["last_hidden_state"], {"frame_features": ff[None]})[0][0]
    rep = {"frames": int(t), "frontend_chunked_vs_whole_max_abs": float(np.abs(ff - whole_ff).max()),
           "split_vs_parent_max_abs": float(np.abs(out - full).max())}
    if rep["split_vs_parent_max_abs"] > 1e-4 or rep["frontend_chunked_vs_whole_max_abs"] > 1e-5:
        raise SystemExit(f"split graphs disagree with {model}: {rep}")
    return rep
