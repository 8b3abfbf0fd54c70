"""The expression model's step graph (role `expression_step`): one output frame per call, with caches.

The audio path and decoder are causal with a bounded receptive field (model.py): every Conformer's attention sees
frames t - band .. t, its depthwise conv the last `conv_kernel` inputs, everything else is per frame. So output
frame t needs, besides its two feature frames, per layer only
- the attention keys and values of frames t - band .. t - 1 (after the layer's qkv projection), and
- the depthwise conv's inputs (the GLU outputs) of frames t - (k - 1) .. t - 1,
which the graph takes as one fixed-shape cache and returns rolled by one frame.

I/O (batch 1; L = audio_layers + decoder_layers, d = width, k = conv_kernel, C = max(band, k - 1) cached frames):
- `features` f32 [1, 2, feature_dim]: feature frames 2t, 2t + 1 (50 Hz); `identity` f32 [1, I], `style` f32 [1, S]
  as for the window graph (offsets from the zero points);
- `cache` f32 [L, 3, C, d]: per layer, slot 0 = attention keys, 1 = values (newest first: row j = frame t-1-j;
  attention reads rows 0 .. band - 1), 2 = depthwise conv inputs (oldest first: row j = frame t-C+j; the conv
  reads the last k - 1 rows);
- `cache_valid` f32 [1, C]: 1 where key row j holds a real frame (newest first), 0 before the stream start;
-> `blendshapes` f32 [1, 1, 52], `cache_out` [L, 3, C, d], `cache_valid_out` [1, C].
Stream start = all zeros: the window graph's left edge is a zero-padded causal conv and an attention over the
frames that exist (masked), which a zero conv cache and `cache_valid` = 0 reproduce exactly.

Profiles: every initializer of the step graph that holds a weight has the name (and the layout) of the same
weight in the window graph it was made from (metadata `parent_sha256`, `parent_initializers`), so the runtime
makes a profile's step graph by copying those initializers out of the profile's merged window model
(`with_parent_weights`). The renaming is found by exporting both graphs of a copy of the model with distinct
random weights and matching initializers by value.
"""
from __future__ import annotations

import copy
import hashlib
import tempfile
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import numpy_helper
from torch import nn

from ..arkit import ARKIT_NAMES
from ..common import ort_session, time_runs
from .export import export_onnx, streaming_windows
from .model import BandAttention, Conformer, ConvModule, ExpressionAdapter

ROLE = "expression_step"
CACHE_SLOTS = 3  # keys, values, conv inputs


def _attention_step(a: BandAttention, x, k_cache, v_cache, valid):
    """x [1, 1, d]; k_cache / v_cache [band, d] newest first; valid [1, band + 1] (1 = key present)."""
    d = x.shape[-1]
    h = a.h
    q, k, v = a.qkv(a.norm(x)).chunk(3, dim=-1)                      # [1, 1, d] each
    keys = torch.cat([k[0], k_cache], dim=0)                          # [B + 1, d]: frames t, t-1, ..
    vals = torch.cat([v[0], v_cache], dim=0)
    qh = q.reshape(1, h, d // h).transpose(0, 1)                      # [h, 1, dh]
    kh = keys.reshape(-1, h, d // h).transpose(0, 1)                  # [h, B + 1, dh]
    vh = vals.reshape(-1, h, d // h).transpose(0, 1)
    att = (qh @ kh.transpose(-1, -2) / (d // h) ** 0.5).reshape(h, -1)  # [h, B + 1]
    att = att + a.rel                                                 # offset j = query - key = j
    att = att.masked_fill(valid < 0.5, float("-inf"))
    att = torch.softmax(att, dim=-1)
    y = (att.unsqueeze(1) @ vh).transpose(0, 1).reshape(1, 1, d)
    return a.proj(y), k[0], v[0]


def _conv_step(c: ConvModule, x, conv_cache):
    """x [1, 1, d]; conv_cache [C, d] oldest first (the last k - 1 rows are read)."""
    y = F.glu(c.pw1(c.norm(x)), dim=-1)                               # [1, 1, d]
    seq = torch.cat([conv_cache[-(c.k - 1):], y[0]], dim=0)            # [k, d]: frames t-k+1 .. t
    z = c.dw(seq.transpose(0, 1).unsqueeze(0)).transpose(1, 2)        # [1, 1, d]
    return c.pw2(F.silu(c.norm2(z))), y[0]


def _conformer_step(l: Conformer, x, cache, valid):
    """cache [3, C, d] of this layer -> (x, new rows: key, value, conv input)."""
    x = x + 0.5 * l.ff1(x)
    b = l.att.band
    a, k, v = _attention_step(l.att, x, cache[0, :b], cache[1, :b], valid[:, : b + 1])
    x = x + a
    c, y = _conv_step(l.conv, x, cache[2])
    x = x + c
    x = x + 0.5 * l.ff2(x)
    return l.norm(x), k, v, y


class StepExport(nn.Module):
    """features [1, 2, D], identity [1, I], style [1, S], cache [L, 3, C, d], cache_valid [1, C] ->
    blendshapes [1, 1, 52], cache_out, cache_valid_out (see the module doc)."""

    def __init__(self, model: ExpressionAdapter):
        super().__init__()
        self.m = model

    def forward(self, features, identity, style, cache, cache_valid):
        m = self.m
        x = m.down(features.transpose(1, 2)).transpose(1, 2)              # [1, 1, d]
        x = m.in_norm(x)
        valid = torch.cat([torch.ones_like(cache_valid[:, :1]), cache_valid], dim=1)  # [1, C + 1]
        rows = []
        layers = list(m.audio) + list(m.decoder)
        for i, l in enumerate(layers):
            if i == len(m.audio):
                x = x + m.cond(torch.cat([identity + m.identity_ref, style + m.style_ref], dim=-1)).unsqueeze(1)
            x, k, v, y = _conformer_step(l, x, cache[i], valid)
            c = cache[i]
            rows.append(torch.stack([torch.cat([k, c[0, :-1]], 0), torch.cat([v, c[1, :-1]], 0),
                                     torch.cat([c[2, 1:], y], 0)]))
        out = torch.sigmoid(m.head(x))
        return out, torch.stack(rows), valid[:, :-1]


def cache_shape(model: ExpressionAdapter) -> tuple[int, int, int, int]:
    cfg = model.cfg
    return (cfg.audio_layers + cfg.decoder_layers, CACHE_SLOTS, cache_frames(model), cfg.width)


def cache_frames(model: ExpressionAdapter) -> int:
    """Frames each cache slot holds: the attention band and the depthwise conv's left context."""
    return max(model.cfg.band, model.cfg.conv_kernel - 1)


def _export_raw(model: ExpressionAdapter, path: Path) -> None:
    model.eval()
    cfg = model.cfg
    args = (torch.zeros(1, 2, cfg.feature_dim), torch.zeros(1, cfg.identity_dim), torch.zeros(1, cfg.style_dim),
            torch.zeros(cache_shape(model)), torch.zeros(1, cache_frames(model)))
    torch.onnx.export(StepExport(model).eval(), args, str(path),
                      input_names=["features", "identity", "style", "cache", "cache_valid"],
                      output_names=["blendshapes", "cache_out", "cache_valid_out"], opset_version=17, dynamo=False)


def _inits(m: onnx.ModelProto) -> dict[str, np.ndarray]:
    return {t.name: numpy_helper.to_array(t) for t in m.graph.initializer}


def _randomised(model: ExpressionAdapter) -> ExpressionAdapter:
    r = copy.deepcopy(model).eval()
    g = torch.Generator().manual_seed(1234)
    with torch.no_grad():
        for t in list(r.parameters()) + list(r.buffers()):
            t.copy_(torch.randn(t.shape, generator=g))
    return r


def parent_names(model: ExpressionAdapter) -> dict[str, str]:
    """Step-graph initializer name -> the window-graph initializer holding the same weight (same layout), found
    on a copy of `model` with distinct random weights (exact value match, unique)."""
    rnd = _randomised(model)
    with tempfile.TemporaryDirectory() as d:
        wp, sp = Path(d) / "w.onnx", Path(d) / "s.onnx"
        export_onnx(rnd, wp, "0")
        _export_raw(rnd, sp)
        win, step = _inits(onnx.load(str(wp))), _inits(onnx.load(str(sp)))
    by_value: dict[tuple, list[str]] = {}
    for n, a in win.items():
        by_value.setdefault((a.dtype.str, a.shape, a.tobytes()), []).append(n)
    out = {}
    for n, a in step.items():
        hits = by_value.get((a.dtype.str, a.shape, a.tobytes()), [])
        if len(hits) > 1:
            raise ValueError(f"step initializer {n} matches several window initializers {hits}")
        if hits and a.size > 1:
            out[n] = hits[0]
    return out


def export_step(model: ExpressionAdapter, path: Path | str, parent: Path | str) -> dict:
    """Writes the step graph of `model` to `path`; `parent` is the window graph (ONNX file) of the same weights,
    whose metadata the step graph inherits and whose initializer names it uses. Raises when a weight of the step
    graph is not in the parent (under the mapped name, equal values)."""
    model.eval()
    path, parent = Path(path), Path(parent)
    names = parent_names(model)
    pm = onnx.load(str(parent))
    pinits = _inits(pm)
    with tempfile.TemporaryDirectory() as d:
        raw = Path(d) / "s.onnx"
        _export_raw(model, raw)
        m = onnx.load(str(raw))
    # The random-weight export must have the same initializers (names, shapes) as this one.
    rnd_check = _randomised(model)
    with tempfile.TemporaryDirectory() as d:
        rp = Path(d) / "r.onnx"
        _export_raw(rnd_check, rp)
        rinits = _inits(onnx.load(str(rp)))
    inits = _inits(m)
    if {k: v.shape for k, v in rinits.items()} != {k: v.shape for k, v in inits.items()}:
        # torch.onnx merges initializers of equal values (e.g. untrained LayerNorm gains), so the names could not
        # be matched to the parent's weights one to one.
        raise ValueError("the step export's initializers differ from those of distinct weights: the model has equal "
                         "weight tensors (untrained?), which the exporter merges")
    for n, a in inits.items():
        if n not in names and a.size > 1 and not np.array_equal(a, rinits[n]):
            raise ValueError(f"step initializer {n} {a.shape} depends on the weights but is not a parent weight")
    rename = {}
    for n, p in names.items():
        if p not in pinits or pinits[p].shape != inits[n].shape:
            raise ValueError(f"parent {parent} has no initializer {p} of shape {inits[n].shape}")
        if not np.array_equal(pinits[p], inits[n]):
            raise ValueError(f"parent {parent}: initializer {p} differs from the weights (not an export of them)")
        rename[n] = p
    g = m.graph
    for t in g.initializer:
        t.name = rename.get(t.name, t.name)
    for node in g.node:
        for i, x in enumerate(node.input):
            if x in rename:
                node.input[i] = rename[x]
    cfg = model.cfg
    meta = {p.key: p.value for p in pm.metadata_props}
    meta.update({
        "role": ROLE, "parent_role": meta.get("role", "expression"),
        "parent_sha256": hashlib.sha256(parent.read_bytes()).hexdigest(),
        "parent_initializers": ",".join(sorted(rename.values())),
        "step_frames": 1, "layers": cfg.audio_layers + cfg.decoder_layers, "band": cfg.band,
        "cache_frames": cache_frames(model),
        "width": cfg.width, "conv_kernel": cfg.conv_kernel,
        "cache_layout": "cache [layers, 3, cache_frames, width]: per layer keys and values (newest first), "
                        "depthwise conv inputs (oldest first); cache_valid [1, cache_frames]: 1 = key row holds a "
                        "frame (newest first); all zeros = stream start; outputs *_out are the caches rolled by one "
                        "frame",
        "output_names": ",".join(ARKIT_NAMES),
    })
    del m.metadata_props[:]
    for k, v in meta.items():
        e = m.metadata_props.add()
        e.key, e.value = k, str(v)
    onnx.checker.check_model(m)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(m, str(path))
    return meta


def with_parent_weights(step_bytes: bytes, parent_bytes: bytes) -> bytes:
    """The step graph with its `parent_initializers` taken from another window graph of the same export (e.g. a
    profile's merged expression model): the runtime's way of running a profile's weights (src/pipeline)."""
    s = onnx.load_from_string(step_bytes)
    meta = {p.key: p.value for p in s.metadata_props}
    shared = set(meta.get("parent_initializers", "").split(",")) - {""}
    src = {t.name: t for t in onnx.load_from_string(parent_bytes).graph.initializer}
    for t in s.graph.initializer:
        if t.name in shared:
            o = src.get(t.name)
            if o is None or list(o.dims) != list(t.dims) or o.data_type != t.data_type:
                raise ValueError(f"parent has no initializer {t.name} {list(t.dims)}")
            t.CopyFrom(o)
    return s.SerializeToString()


def zero_cache(sess) -> dict[str, np.ndarray]:
    meta = sess.get_modelmeta().custom_metadata_map
    L, C, d = int(meta["layers"]), int(meta["cache_frames"]), int(meta["width"])
    return {"cache": np.zeros((L, CACHE_SLOTS, C, d), np.float32), "cache_valid": np.zeros((1, C), np.float32)}


def run_steps(sess, f, i, s) -> np.ndarray:
    """Runs the step graph over features [1, 2T, D] from the stream start -> [T, 52]."""
    c = zero_cache(sess)
    out = []
    for t in range(f.shape[1] // 2):
        y, c["cache"], c["cache_valid"] = sess.run(None, {"features": f[:, 2 * t: 2 * t + 2], "identity": i,
                                                          "style": s, **c})
        out.append(y[0])
    return np.concatenate(out)


def check_step(step, parent, frames=120, seed=0) -> dict:
    """Max |step graph - the runtime's windows of the parent| (context = the parent's, one frame per window) from
    the stream start over `frames` output frames of random features and conditioning, and per-call medians (ms,
    1 thread) of both."""
    rng = np.random.default_rng(seed)
    ss = ort_session(step)
    ws = ort_session(parent)
    meta = ws.get_modelmeta().custom_metadata_map
    d, idim, sdim = int(meta["feature_dim"]), int(meta["identity_dim"]), int(meta["style_dim"])
    context = int(meta["context"])
    f = rng.standard_normal((1, 2 * frames, d)).astype(np.float32)
    i = (0.3 * rng.standard_normal((1, idim))).astype(np.float32)
    s = (0.3 * rng.standard_normal((1, sdim))).astype(np.float32)
    y = run_steps(ss, f, i, s)
    w = streaming_windows(ws, f, i, s, context, step=1)
    start = min(frames, context + 1)
    c = zero_cache(ss)
    step_ms = time_runs(ss, {"features": f[:, :2], "identity": i, "style": s, **c}, 200, warmup=10)
    win_ms = time_runs(ws, {"features": f[:, : 2 * (context + 1)], "identity": i, "style": s}, 200, warmup=10)
    return {"frames": frames, "step_vs_window": float(np.abs(y - w).max()),
            "step_vs_window_start": float(np.abs(y[:start] - w[:start]).max()),
            "step_median_ms": float(np.median(step_ms)), "window_median_ms": float(np.median(win_ms)),
            "window_frames": context + 1}
