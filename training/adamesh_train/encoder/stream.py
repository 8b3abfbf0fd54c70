"""The streaming step graph of the speech encoder's context part (position conv + band-limited transformer), run
incrementally with a fixed-size state: per runtime hop only the new frames of every layer are computed.

    python -m adamesh_train.encoder stream-export --model models/speech_encoder.onnx

`<stem>.stream.onnx` (role `speech_encoder_stream`):
- inputs: `frame_features` f32 [1, n, D] (the front-end's rows of the n new frames, n >= 1), `state` f32
  [1, S, D] (the previous call's `state_out`; zeros at the start of a stream), `past_frames` i64 [1] (frames fed
  before this call);
- outputs: `last_hidden_state` f32 [1, n + lookahead, D], `state_out` f32 [1, S, D].

Why it is exact. Let e be the frames fed so far (after this call). With the position conv ([t-P, t+P], P = K // 2,
zero padding) and per-layer attention [t - left_i, t + right_i], the whole-sequence-up-to-e value of every layer's
output at frame t is *final* (the same for any later e) once t <= e - 1 - f with f = P for the conv output and
f_{i+1} = f_i + right_i for layer i's. The runtime's windowed path runs the context graph on the window that ends
at e (its missing future is cut off: attention sees no frame >= e, the conv pads zero there), so its frames are
those "truncated at e" values. The state holds only final rows: the last 2P frame features and, per layer i, its
input h_i at the left_i + right_i frames before its last f_i provisional ones. A call recomputes the provisional
tail of every layer from the cached final rows and the new features, truncated at e: the n + f_L output frames
[e - n - f_L, e) are exactly the window path's values for a window ending at e (f_L = the contract's lookahead).
Frames before the stream start are masked (`past_frames`), so the start and a reset equal a window that begins at
frame 0. The layout of `state` is in the metadata (`state_layout`).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import nn

from ..common import ort_session, sha256_file
from ..corpus.audio import read_wav, resample
from .model import HOP, RECEPTIVE_FIELD, SAMPLE_RATE
from .onnx_io import add_metadata, read_metadata

STREAM_INPUTS = ("frame_features", "state", "past_frames")
STREAM_OUTPUTS = ("last_hidden_state", "state_out")
LN_EPS = 1e-5


@dataclass
class LayerWeights:
    ln1: tuple
    q: tuple  # (W [D, D] as MatMul's B, bias)
    k: tuple
    v: tuple
    o: tuple
    ln2: tuple
    ff1: tuple
    ff2: tuple


@dataclass
class ContextWeights:
    conv_w: np.ndarray  # [D, D / groups, K]
    conv_b: np.ndarray
    groups: int
    layers: list
    final_ln: tuple
    heads: int


def _consts(m: onnx.ModelProto) -> dict:
    vals = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    for n in m.graph.node:  # in topological order: an Identity of a constant (the exporter's deduplicated
        # equal initializers, e.g. layer norms still at their initial values) is that constant
        if n.op_type == "Constant" and n.attribute and n.attribute[0].name == "value":
            vals[n.output[0]] = numpy_helper.to_array(n.attribute[0].t)
        elif n.op_type == "Identity" and n.input[0] in vals:
            vals[n.output[0]] = vals[n.input[0]]
    return vals


def _node(m: onnx.ModelProto, suffix: str) -> onnx.NodeProto:
    """The node whose name ends with `/suffix` (whole path components: `conv_layers.0/...` is not `layers.0/...`)."""
    suffix = "/" + suffix.lstrip("/")
    hits = [n for n in m.graph.node if n.name.endswith(suffix)]
    if len(hits) != 1:
        raise SystemExit(f"expected one node named *{suffix}, found {len(hits)}")
    return hits[0]


def read_weights(path: Path, n_layers: int, heads: int) -> ContextWeights:
    """The context part's weights from an exported speech encoder (the whole model or its context graph), found
    by the node names of the torch export (`/layers.{i}/attention/q_proj/MatMul`, ...): the same values, bit for
    bit."""
    m = onnx.load(str(path))
    c = _consts(m)

    def arr(name):
        if name not in c:
            raise SystemExit(f"{path}: {name} is not a constant")
        return c[name].astype(np.float32)

    def lin(prefix):
        mm = _node(m, prefix + "/MatMul")
        add = _node(m, prefix + "/Add")
        b = [x for x in add.input if x != mm.output[0]]
        return arr(mm.input[1]), arr(b[0])

    def ln(prefix):
        n = _node(m, prefix + "/LayerNormalization")
        eps = [a.f for a in n.attribute if a.name == "epsilon"]
        if eps and abs(eps[0] - LN_EPS) > 1e-9:
            raise SystemExit(f"{path}: layer norm epsilon {eps[0]}, expected {LN_EPS}")
        return arr(n.input[1]), arr(n.input[2])

    conv = _node(m, "pos_conv_embed/conv/Conv")
    groups = [a.i for a in conv.attribute if a.name == "group"]
    layers = []
    for i in range(n_layers):
        p = f"layers.{i}"
        layers.append(LayerWeights(
            ln1=ln(f"{p}/layer_norm"), q=lin(f"{p}/attention/q_proj"), k=lin(f"{p}/attention/k_proj"),
            v=lin(f"{p}/attention/v_proj"), o=lin(f"{p}/attention/out_proj"), ln2=ln(f"{p}/final_layer_norm"),
            ff1=lin(f"{p}/feed_forward/intermediate_dense"), ff2=lin(f"{p}/feed_forward/output_dense")))
    if any(n.name.endswith(f"/layers.{n_layers}/layer_norm/LayerNormalization") for n in m.graph.node):
        raise SystemExit(f"{path} has more than {n_layers} layers")
    return ContextWeights(conv_w=arr(conv.input[1]), conv_b=arr(conv.input[2]), groups=groups[0] if groups else 1,
                          layers=layers, final_ln=_final_ln(m, arr), heads=heads)


def _final_ln(m: onnx.ModelProto, arr) -> tuple:
    """The encoder's last LayerNorm: `/layer_norm/...` in a context graph, `.../encoder/layer_norm/...` in a
    whole model (not a layer's `/layers.i/layer_norm`)."""
    hits = [n for n in m.graph.node if n.op_type == "LayerNormalization"
            and (n.name == "/layer_norm/LayerNormalization" or n.name.endswith("encoder/layer_norm/LayerNormalization"))]
    if len(hits) != 1:
        raise SystemExit(f"expected one final encoder layer norm, found {len(hits)}")
    return arr(hits[0].input[1]), arr(hits[0].input[2])


@dataclass(frozen=True)
class StreamLayout:
    """Rows of `state` (frames of width D): the last 2P frame features, then per layer i the keys and the values
    (before the split into heads) of its c_i = left_i + right_i final key frames and its input h_i of the last
    right_i of them (their layer output is still provisional: recomputed every call)."""
    pos_half: int          # P = K // 2
    left: tuple
    right: tuple

    @property
    def tails(self) -> list[int]:
        """f_i: provisional trailing frames of h_i (h_0 = features + position conv)."""
        f = [self.pos_half]
        for r in self.right:
            f.append(f[-1] + r)
        return f

    @property
    def caches(self) -> list[int]:
        return [lo + r for lo, r in zip(self.left, self.right)]

    @property
    def rows(self) -> int:
        return 2 * self.pos_half + sum(2 * c + r for c, r in zip(self.caches, self.right))

    @property
    def lookahead(self) -> int:
        return self.tails[-1]

    def describe(self) -> str:
        parts = [f"features:{2 * self.pos_half}"]
        for i, (c, r) in enumerate(zip(self.caches, self.right)):
            parts += [f"layer{i}_keys:{c}", f"layer{i}_values:{c}", f"layer{i}_input:{r}"]
        return ",".join(parts)


def _lin(x, wb):
    return x @ wb[0] + wb[1]


class StreamStep(nn.Module):
    """One call of the streaming graph (see the module doc). Plain torch ops in the exported graph's order."""

    def __init__(self, w: ContextWeights, layout: StreamLayout):
        super().__init__()
        self.layout = layout
        self.heads = w.heads
        self.groups = w.groups
        self.d = int(w.conv_w.shape[0])
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a))  # noqa: E731
        self.conv_w, self.conv_b = nn.Parameter(t(w.conv_w)), nn.Parameter(t(w.conv_b))
        self.params = nn.ParameterList()
        self.lw = []
        for lw in w.layers:
            ent = {}
            for k in ("ln1", "q", "k", "v", "o", "ln2", "ff1", "ff2"):
                a, b = getattr(lw, k)
                pa, pb = nn.Parameter(t(a)), nn.Parameter(t(b))
                self.params.append(pa)
                self.params.append(pb)
                ent[k] = (pa, pb)
            self.lw.append(ent)
        self.fln = (nn.Parameter(t(w.final_ln[0])), nn.Parameter(t(w.final_ln[1])))
        self.params.append(self.fln[0])
        self.params.append(self.fln[1])

    def _layer(self, ent, h_q, k_cache, v_cache, n_new, key_frame0, left: int, right: int):
        """Layer i on its query rows `h_q` (h_i at [e_prev - f_i - r_i, e): the last r_i final rows, then the
        n_new = n + f_i new or provisional ones) with the cached keys / values of the c_i final rows before
        those. Returns h_{i+1} at the query frames and the keys / values of all c_i + n_new key frames."""
        d = self.d
        hd = d // self.heads
        x = nn.functional.layer_norm(h_q, (d,), ent["ln1"][0], ent["ln1"][1], LN_EPS)
        tq = x.shape[1]
        xn = x[:, tq - n_new:]
        k_all = torch.cat([k_cache, _lin(xn, ent["k"])], 1)
        v_all = torch.cat([v_cache, _lin(xn, ent["v"])], 1)
        tk = k_all.shape[1]
        q = _lin(x, ent["q"]).reshape(1, tq, self.heads, hd).transpose(1, 2)
        k = k_all.reshape(1, tk, self.heads, hd).permute(0, 2, 3, 1)
        v = v_all.reshape(1, tk, self.heads, hd).transpose(1, 2)
        sc = (q @ k) * (hd ** -0.5)
        jq = torch.arange(tq).unsqueeze(1)
        jk = torch.arange(tk).unsqueeze(0)
        rel = jk - jq - (tk - tq)  # key frame - query frame (both ranges end at e)
        ok = (rel >= -left) & (rel <= right) & ((jk + key_frame0) >= 0)
        mask = torch.where(ok, torch.zeros(()), torch.full((), torch.finfo(torch.float32).min / 2))
        a = torch.softmax(sc + mask, dim=-1) @ v
        a = a.transpose(1, 2).reshape(1, tq, d)
        h = h_q + _lin(a, ent["o"])
        y = nn.functional.layer_norm(h, (d,), ent["ln2"][0], ent["ln2"][1], LN_EPS)
        y = _lin(y, ent["ff1"])
        y = y * 0.5 * (1.0 + torch.erf(y / 1.4142135381698608))
        return h + _lin(y, ent["ff2"]), k_all, v_all

    def forward(self, frame_features, state, past_frames):
        lay = self.layout
        p = lay.pos_half
        f = lay.tails
        d = self.d
        fc = 2 * p
        feats = torch.cat([state[:, :fc], frame_features], 1)          # frames [e_prev - 2P, e)
        padded = torch.cat([feats, torch.zeros(1, p, d)], 1)              # zero beyond e
        conv = nn.functional.conv1d(padded.transpose(1, 2), self.conv_w, self.conv_b, groups=self.groups)
        conv = conv * 0.5 * (1.0 + torch.erf(conv / 1.4142135381698608))
        h_new = feats[:, p:] + conv.transpose(1, 2)                       # h_0 at [e_prev - P, e)
        outs = [feats[:, feats.shape[1] - fc:]]
        row = fc
        past = past_frames.reshape(())
        for i, (ent, lo, r, c) in enumerate(zip(self.lw, lay.left, lay.right, lay.caches)):
            k_cache, v_cache = state[:, row:row + c], state[:, row + c:row + 2 * c]
            h_tail = state[:, row + 2 * c:row + 2 * c + r]
            row += 2 * c + r
            n_new = h_new.shape[1]                                        # n + f_i rows: [e_prev - f_i, e)
            h_q = torch.cat([h_tail, h_new], 1)                           # h_i at [e_prev - f_i - r, e)
            h_next, k_all, v_all = self._layer(ent, h_q, k_cache, v_cache, n_new, past - f[i] - c, lo, r)
            # the final rows for the next call: keys / values of [e - f_i - c, e - f_i), h_i of [e - f_i - r, e - f_i)
            tk, tq = k_all.shape[1], h_q.shape[1]
            outs += [k_all[:, tk - f[i] - c:tk - f[i]], v_all[:, tk - f[i] - c:tk - f[i]],
                     h_q[:, tq - f[i] - r:tq - f[i]]]
            h_new = h_next                                                # h_{i+1} at [e_prev - f_{i+1}, e)
        y = nn.functional.layer_norm(h_new, (d,), self.fln[0], self.fln[1], LN_EPS)
        return y, torch.cat(outs, 1)


def stream_step(path: Path) -> tuple[StreamStep, StreamLayout, dict]:
    meta = read_metadata(path)
    left = tuple(int(v) for v in meta["attention_left"].split(","))
    right = tuple(int(v) for v in meta["attention_right"].split(","))
    m = onnx.load(str(path))
    conv = _node(m, "pos_conv_embed/conv/Conv")
    kshape = _consts(m)[conv.input[1]].shape
    k = int(kshape[-1])
    if k % 2 != 1:
        raise SystemExit(f"{path}: position conv kernel {k}: only odd kernels stream exactly this way")
    heads = int(meta.get("heads", 0)) or _heads(m)
    layout = StreamLayout(k // 2, left, right)
    if layout.lookahead != int(meta["lookahead"]):
        raise SystemExit(f"{path}: lookahead {meta['lookahead']} but the layout gives {layout.lookahead}")
    w = read_weights(path, len(left), heads)
    return StreamStep(w, layout).eval(), layout, meta


def _heads(m: onnx.ModelProto) -> int:
    """Heads from the attention reshape constant [-1, head_dim] of layer 0 (D / head_dim)."""
    c = _consts(m)
    n = _node(m, "layers.0/attention/Concat")
    hd = int(c[n.input[3]].reshape(-1)[0])
    d = _consts(m)[_node(m, "layers.0/attention/q_proj/MatMul").input[1]].shape[1]
    return int(d) // hd


def export_stream(model: Path, out: Path | None = None, check_seconds: float = 4.0) -> tuple[Path, dict]:
    """Writes `<stem>.stream.onnx` beside `model` (a speech encoder file, or its context graph) and checks it
    against the context part on random features (`check`)."""
    model = Path(model)
    stem = model.name[: -len(".onnx")]
    for suffix in (".context", ".stream"):
        stem = stem[: -len(suffix)] if stem.endswith(suffix) else stem
    out = Path(out) if out else model.parent / f"{stem}.stream.onnx"
    step, layout, meta = stream_step(model)
    d = int(meta["feature_dim"])
    x = torch.randn(1, 2, d)
    st = torch.zeros(1, layout.rows, d)
    past = torch.tensor([7], dtype=torch.int64)
    with torch.no_grad():
        torch.onnx.export(step, (x, st, past), str(out), input_names=list(STREAM_INPUTS),
                          output_names=list(STREAM_OUTPUTS),
                          dynamic_axes={"frame_features": {1: "frames"}, "last_hidden_state": {1: "out_frames"}},
                          opset_version=17, dynamo=False)
    parent = model
    if meta.get("role") == "speech_encoder_context" and meta.get("parent_sha256"):
        parent_sha = meta["parent_sha256"]
    else:
        parent_sha = sha256_file(parent)
    base = {k: v for k, v in meta.items() if k not in ("role", "description", "parent_sha256")}
    m = onnx.load(str(out))
    del m.metadata_props[:]
    full_meta = {**base, "role": "speech_encoder_stream", "parent_sha256": parent_sha,
                 "state_rows": layout.rows, "state_layout": layout.describe(), "stream_lookahead": layout.lookahead,
                 "heads": step.heads,
                 "description": f"streaming step of the position conv + band-limited transformer of {stem}.onnx: "
                                f"new frame features + state -> the last n + {layout.lookahead} frames + state"}
    for k, v in full_meta.items():
        p = m.metadata_props.add()
        p.key, p.value = str(k), str(v)
    for v in m.graph.input:
        if v.name == "past_frames":
            dims = v.type.tensor_type.shape.dim
            del dims[:]
            dims.add().dim_value = 1
    onnx.checker.check_model(m)
    onnx.save(m, str(out))
    return out, {"layout": layout.describe(), "rows": layout.rows}


def run_stream(sess, feats: np.ndarray, rows: int, chunks: list[int]) -> list[np.ndarray]:
    """Feeds feature rows [T, D] in chunks of the given sizes from a zero state; returns each call's output."""
    d = feats.shape[1]
    st = np.zeros((1, rows, d), np.float32)
    outs, at = [], 0
    for n in chunks:
        y, st = sess.run(list(STREAM_OUTPUTS), {"frame_features": feats[None, at:at + n],
                                                 "state": st, "past_frames": np.array([at], np.int64)})
        at += n
        outs.append(y[0])
    return outs


def windowed_context(ctx_sess, feats: np.ndarray, context: int, step: int, lookahead: int) -> np.ndarray:
    """The runtime's windowed path on frame features (src/pipeline/encoder.rs): frames [first, first + step) from
    the context graph on rows [first - context, first + step + lookahead), cut at the rows there are."""
    t = feats.shape[0]
    out = []
    for first in range(0, t - lookahead - step + 1, step):
        w0 = max(0, first - context)
        y = ctx_sess.run(["last_hidden_state"], {"frame_features": feats[None, w0:first + step + lookahead]})[0][0]
        out.append(y[first - w0:first - w0 + step])
    return np.concatenate(out, 0)


def streamed(stream_sess, rows: int, feats: np.ndarray, step: int, lookahead: int) -> np.ndarray:
    """The runtime's streamed path (src/pipeline/encoder.rs): the first call feeds step + lookahead rows, then
    step rows per call; frames [first, first + step) are the rows [-(lookahead + step), -lookahead) of the call's
    output (it ends at the last row fed). `lookahead` up to the graph's `stream_lookahead`."""
    t = feats.shape[0]
    chunks = [step + lookahead] + [step] * ((t - lookahead - step) // step)
    outs = run_stream(stream_sess, feats, rows, chunks)
    res = []
    for y in outs:
        res.append(y[len(y) - lookahead - step: len(y) - lookahead])
    return np.concatenate(res, 0)


def check(stream: Path, ctx: Path, feats: np.ndarray, context: int, lookaheads=(0, 1, 2, 4), step: int = 2) -> dict:
    """Max abs difference streamed vs windowed per lookahead, on feature rows `feats` [T, D]."""
    meta = read_metadata(stream)
    rows = int(meta["state_rows"])
    ss, cs = ort_session(stream), ort_session(ctx)
    rep = {}
    for la in lookaheads:
        w = windowed_context(cs, feats, context, step, la)
        s = streamed(ss, rows, feats, step, la)
        rep[f"lookahead_{la}_max_abs"] = float(np.abs(w - s).max())
    return rep


def bench(stream: Path, ctx: Path, repeats: int = 300, context: int = 25, step: int = 2, lookahead: int = 4,
          rounds: int = 6) -> dict:
    """Median CPU ms per hop: the stream graph on `step` new frames vs the context graph on the window, timed in
    alternating rounds (a shared machine's load then weighs on both alike)."""
    meta = read_metadata(stream)
    rows, d = int(meta["state_rows"]), int(meta["feature_dim"])
    r = np.random.default_rng(0)
    ss, cs = ort_session(stream), ort_session(ctx)
    win = (r.standard_normal((1, context + step + lookahead, d))).astype(np.float32)
    feed = {"frame_features": win[:, :step], "state": r.standard_normal((1, rows, d)).astype(np.float32),
            "past_frames": np.array([100], np.int64)}
    calls = {"stream": lambda: ss.run(None, feed), "context": lambda: cs.run(None, {"frame_features": win})}
    times: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(rounds):
        for k, fn in calls.items():
            for _ in range(10):
                fn()
            for _ in range(max(1, repeats // rounds)):
                c0 = time.thread_time()
                fn()
                times[k].append(time.thread_time() - c0)
    return {"stream_cpu_ms": round(float(np.median(times["stream"])) * 1000, 4),
            "context_cpu_ms": round(float(np.median(times["context"])) * 1000, 4),
            "loadavg_1min": round(os.getloadavg()[0], 2)}


def wav_features(front_sess, path: Path, step: int = 2, lookahead: int = 4) -> np.ndarray:
    """Front-end rows of a WAV (resampled to 16 kHz) with the end padded with silence like the runtime's
    `finish()`: every frame that saw audio, rounded up to `step`, plus `lookahead` rows."""
    x, sr = read_wav(path)
    if sr != SAMPLE_RATE:
        x = resample(x, sr, SAMPLE_RATE)
    want = -(-(-(-len(x) // HOP)) // step) * step
    need = (want - 1 + lookahead) * HOP + RECEPTIVE_FIELD
    x = np.concatenate([x, np.zeros(max(0, need - len(x)), np.float32)]).astype(np.float32)
    return front_sess.run(["frame_features"], {"input_values": x[None]})[0][0]


def stream_report(stream: Path, model: Path, wav_dir: Path | None = None, max_wavs: int = 20) -> dict:
    """Streamed vs windowed (the context graph beside `model`) at the runtime's lookaheads, on random features
    and, with `wav_dir`, on the first `max_wavs` WAVs under it (sorted)."""
    model = Path(model)
    stem = model.name[: -len(".onnx")].removesuffix(".context")
    ctx = model.parent / f"{stem}.context.onnx"
    front = model.parent / f"{stem}.frontend.onnx"
    meta = read_metadata(stream)
    context = int(meta["context"])
    d = int(meta["feature_dim"])
    r = np.random.default_rng(0)
    rep = {"random": check(stream, ctx, r.standard_normal((120, d)).astype(np.float32), context)}
    if wav_dir is not None:
        fs = ort_session(front)
        worst: dict[str, float] = {}
        wavs = sorted(Path(wav_dir).rglob("*.wav"))[:max_wavs]
        frames = 0
        for w in wavs:
            f = wav_features(fs, w)
            frames += len(f)
            for k, v in check(stream, ctx, f, context).items():
                worst[k] = max(worst.get(k, 0.0), v)
        rep["wavs"] = {"dir": str(wav_dir), "files": len(wavs), "frames": frames, **worst}
    return rep


def quantize_stream(src: Path, dst: Path, per_channel: bool = False) -> Path:
    """Dynamic int8 quantization of the stream graph's MatMuls (onnxruntime.quantization); metadata kept. Per
    tensor by default: per-channel MatMul weights came out less accurate here (models/speech_encoder.md)."""
    from onnxruntime.quantization import QuantType, quantize_dynamic  # only the int8 variant needs it

    meta = read_metadata(src)
    quantize_dynamic(str(src), str(dst), op_types_to_quantize=["MatMul"], weight_type=QuantType.QInt8,
                     per_channel=per_channel)
    meta["quantization"] = f"int8 dynamic, MatMul only, per-{'channel' if per_channel else 'tensor'}"
    add_metadata(dst, meta)
    return dst


def int8_report(fp32: Path, int8: Path, front: Path, wavs: list[Path], kmeans: Path | None = None,
                lookahead: int = 2, step: int = 2, repeats: int = 300) -> dict:
    """The int8 stream graph against fp32 on WAVs, streamed at `lookahead`: mean relative L2 of the features,
    agreement of their argmax and (with `kmeans`, [K, D] centroids) of their nearest centroid; and the median
    CPU ms per hop of both."""
    rows = int(read_metadata(fp32)["state_rows"])
    fs, s32, s8 = ort_session(front), ort_session(fp32), ort_session(int8)
    km = np.load(kmeans) if kmeans is not None else None
    rel, arg, near, worst = [], [], [], 0.0
    for w in wavs:
        f = wav_features(fs, w)
        a = streamed(s32, rows, f, step, lookahead)
        b = streamed(s8, rows, f, step, lookahead)
        rel.append(float(np.linalg.norm(a - b) / (np.linalg.norm(a) + 1e-12)))
        arg.append(float((a.argmax(-1) == b.argmax(-1)).mean()))
        worst = max(worst, float(np.abs(a - b).max()))
        if km is not None:
            na = ((a[:, None, :] - km[None]) ** 2).sum(-1).argmin(-1)
            nb = ((b[:, None, :] - km[None]) ** 2).sum(-1).argmin(-1)
            near.append(float((na == nb).mean()))
    d = int(read_metadata(fp32)["feature_dim"])
    r = np.random.default_rng(0)
    feed = {"frame_features": r.standard_normal((1, step, d)).astype(np.float32),
            "state": r.standard_normal((1, rows, d)).astype(np.float32), "past_frames": np.array([100], np.int64)}

    def med(sess):
        for _ in range(10):
            sess.run(None, feed)
        cpu = []
        for _ in range(repeats):
            c0 = time.thread_time()
            sess.run(None, feed)
            cpu.append(time.thread_time() - c0)
        return round(float(np.median(cpu)) * 1000, 4)

    return {"files": len(wavs), "lookahead": lookahead, "mean_rel_l2": float(np.mean(rel or [0])),
            "argmax_agreement": float(np.mean(arg or [1])),
            "kmeans_agreement": float(np.mean(near)) if near else None, "max_abs_diff": worst,
            "fp32_cpu_ms": med(s32), "int8_cpu_ms": med(s8), "loadavg_1min": round(os.getloadavg()[0], 2)}
