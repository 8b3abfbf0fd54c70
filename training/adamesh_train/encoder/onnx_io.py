"""ONNX export with the runtime's model contract, int8 (MatMul-only) quantization, the runtime's window emulation
and cost measurement."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import onnx
import torch

from ..common import ort_session
from .model import FRAME_RATE, HOP, RECEPTIVE_FIELD, SAMPLE_RATE, ExportWrapper


def add_metadata(path: Path, meta: dict, feature_dim: int | None = None) -> None:
    """Replaces the metadata_props; with `feature_dim`, also declares the I/O shapes of the contract:
    input_values [1, samples], last_hidden_state [1, frames, feature_dim]."""
    m = onnx.load(str(path))
    if feature_dim is not None:
        (i,), (o,) = m.graph.input, m.graph.output
        di, do = i.type.tensor_type.shape.dim, o.type.tensor_type.shape.dim
        di[0].Clear(); di[0].dim_value = 1
        di[1].Clear(); di[1].dim_param = "samples"
        do[0].Clear(); do[0].dim_value = 1
        do[1].Clear(); do[1].dim_param = "frames"
        do[2].Clear(); do[2].dim_value = int(feature_dim)
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = str(k), str(v)
    onnx.save(m, str(path))


def read_metadata(path: Path) -> dict:
    m = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in m.metadata_props}


def contract_metadata(version: str, feature_dim: int, context: int, lookahead: int, **extra) -> dict:
    meta = {"role": "speech_encoder", "version": version, "sample_rate": SAMPLE_RATE, "frame_rate": FRAME_RATE,
            "feature_dim": feature_dim, "hop": HOP, "receptive_field": RECEPTIVE_FIELD, "context": context,
            "lookahead": lookahead}
    meta.update(extra)
    return {k: str(v) for k, v in meta.items()}


def export_module(module: torch.nn.Module, path: Path, meta: dict, samples: int = 16000) -> Path:
    """Exports `module(input_values [1, S]) -> [1, T, D]` with dynamic S and T (opset 17, TorchScript exporter)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = module.eval()
    x = torch.randn(1, samples) * 0.1
    with torch.no_grad():
        torch.onnx.export(module, (x,), str(path), input_names=["input_values"],
                          output_names=["last_hidden_state"],
                          dynamic_axes={"input_values": {1: "samples"}, "last_hidden_state": {1: "frames"}},
                          opset_version=17, dynamo=False)
    # keep the file self-contained (no external data) and add the contract
    add_metadata(path, meta, int(meta["feature_dim"]))
    return path


def export_encoder(model, path: Path, version: str, **extra) -> Path:
    cfg = model.cfg
    meta = contract_metadata(version, cfg.hidden, cfg.context, cfg.lookahead, **extra)
    ctx = getattr(model, "without_masked_prediction", None)
    if ctx is None:
        return export_module(ExportWrapper(model), path, meta)
    with ctx():  # training-only parameters out of the traced module: the same file as without them
        return export_module(ExportWrapper(model), path, meta)


def quantize_int8(src: Path, dst: Path) -> Path:
    """Dynamic int8 quantization of MatMul only (int8 convs were slower here, ASSETS.md); metadata kept."""
    from onnxruntime.quantization import QuantType, quantize_dynamic  # only the int8 export needs it

    meta = read_metadata(src)
    quantize_dynamic(str(src), str(dst), op_types_to_quantize=["MatMul"], weight_type=QuantType.QInt8)
    meta["quantization"] = "int8 dynamic, MatMul only (onnxruntime.quantization)"
    add_metadata(dst, meta)
    return dst


def run(sess, x: np.ndarray) -> np.ndarray:
    return sess.run(["last_hidden_state"], {"input_values": np.asarray(x, np.float32)[None]})[0][0]


def windowed(fn, audio: np.ndarray, context: int, step: int, lookahead: int) -> np.ndarray:
    """The runtime's EncoderStage (src/pipeline/encoder.rs) in Python: frames in steps of `step`, each from a window
    of `context` frames before, `lookahead` after; the end padded with silence like `finish()`. `fn(samples) ->
    [T, D]`. Returns the frames of the whole stream, [ceil(n / hop) rounded up to steps, D]."""
    n = len(audio)
    total = -(-n // HOP)
    want = -(-total // step) * step
    end_needed = (want - 1 + lookahead) * HOP + RECEPTIVE_FIELD
    buf = np.concatenate([audio, np.zeros(max(0, end_needed - n), np.float32)]).astype(np.float32)
    out = []
    for first in range(0, want, step):
        last = first + step - 1
        w0 = max(0, first - context)
        y = fn(buf[w0 * HOP:(last + lookahead) * HOP + RECEPTIVE_FIELD])
        off = first - w0
        out.append(y[off:off + step])
    return np.concatenate(out, 0)


def full(fn, audio: np.ndarray, lookahead: int, step: int = 2) -> np.ndarray:
    """Whole-utterance features with the same end padding as `windowed`."""
    n = len(audio)
    want = -(-(-(-n // HOP)) // step) * step
    end_needed = (want - 1 + lookahead) * HOP + RECEPTIVE_FIELD
    buf = np.concatenate([audio, np.zeros(max(0, end_needed - n), np.float32)]).astype(np.float32)
    return fn(buf)[:want]


def bench_window(path: Path, context: int, step: int = 2, lookahead: int = 4, repeats: int = 200,
                 threads: int = 1) -> dict:
    """Cost of one runtime window (context + step + lookahead frames, every step * 20 ms) and of 1 s of audio.
    Wall time and, with 1 thread (ONNX Runtime then computes on the calling thread), the thread's CPU time: on a
    shared, oversubscribed machine the CPU time is the figure that says what the model costs, the wall time
    includes waiting for a core."""
    sess = ort_session(path, threads)
    frames = context + step + lookahead
    x = (np.random.default_rng(0).standard_normal((frames - 1) * HOP + RECEPTIVE_FIELD) * 0.05).astype(np.float32)
    sec = (np.random.default_rng(1).standard_normal(16000) * 0.05).astype(np.float32)

    def timed(a, n):
        for _ in range(5):
            run(sess, a)
        wall, cpu = [], []
        for _ in range(n):
            t0, c0 = time.perf_counter(), time.thread_time()
            run(sess, a)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        return np.array(wall) * 1000, np.array(cpu) * 1000

    w_wall, w_cpu = timed(x, repeats)
    s_wall, s_cpu = timed(sec, max(10, repeats // 10))
    period_ms = step * 1000 / FRAME_RATE
    cpu_med = float(np.median(w_cpu))
    return {"window_frames": frames, "window_samples": len(x), "period_ms": period_ms, "threads": threads,
            "window_cpu_ms_median": round(cpu_med, 3), "window_cpu_ms_min": round(float(w_cpu.min()), 3),
            "window_wall_ms_median": round(float(np.median(w_wall)), 3),
            "window_wall_ms_p90": round(float(np.percentile(w_wall, 90)), 3),
            "core_share_cpu": round(cpu_med / period_ms, 4),
            "core_share_wall": round(float(np.median(w_wall)) / period_ms, 4),
            "cpu_ms_per_audio_second": round(float(np.median(s_cpu)), 3),
            "wall_ms_per_audio_second": round(float(np.median(s_wall)), 3),
            "loadavg_1min": round(os.getloadavg()[0], 2)}
