"""Helpers every part of the toolkit shares: sha256 of files and bytes, timestamped log lines, torch on one thread,
ONNX Runtime sessions with the runtime's thread budget, atomic torch saves and the timing loop of one graph call.

torch and onnxruntime are imported inside the functions that need them: the corpus tools import this module and run
without torch, and every CLI starts faster (a heavy optional dependency, not a hidden import cycle).
"""
from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np

_CHUNK = 1 << 20


def sha256_bytes(data: bytes | bytearray | memoryview) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path | str) -> str:
    """Hex sha256 of the file at `path`, read in 1 MiB chunks (model files can be large)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(_CHUNK), b""):
            h.update(chunk)
    return h.hexdigest()


def hash_int(key: str, hex_digits: int = 8) -> int:
    """The first `hex_digits` hex digits of the sha256 of `key` (UTF-8) as an integer: a seed or a choice that
    depends on a name only (not on a seed, the order of work or the corpus size)."""
    return int(sha256_bytes(key.encode())[:hex_digits], 16)


def hash_fraction(key: str) -> float:
    """A stable number in [0, 1) from `key`: its first 32 sha256 bits / 2^32 (hash splits of corpus rows)."""
    return hash_int(key, 8) / 2 ** 32


def log(msg: str, fh=None) -> None:
    """Prints `HH:MM:SS msg` (flushed); also appends the line to the open text file `fh` when given."""
    line = f"{time.strftime('%H:%M:%S')} {msg}"
    print(line, flush=True)
    if fh is not None:
        fh.write(line + "\n")
        fh.flush()


def torch_threads(threads: int = 1) -> None:
    """torch on `threads` intra-op threads and one inter-op thread (inter-op can only be set before torch's first
    parallel work; later calls leave it as it is)."""
    import torch  # heavy: only the commands that train or export load it

    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass


def ort_session(model: Path | str | bytes, threads: int = 1):
    """An onnxruntime CPU session of an ONNX file (path) or of an ONNX file's bytes, as the runtime runs it:
    `threads` intra-op threads, one inter-op thread, no spinning threads."""
    import onnxruntime as ort  # heavy: only the commands that run graphs load it

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    src = bytes(model) if isinstance(model, (bytes, bytearray, memoryview)) else str(model)
    return ort.InferenceSession(src, so, providers=["CPUExecutionProvider"])


def time_runs(sess, feed: dict, runs: int, warmup: int) -> np.ndarray:
    """Milliseconds of `runs` calls `sess.run(None, feed)` after `warmup` untimed ones (numpy array)."""
    for _ in range(warmup):
        sess.run(None, feed)
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        sess.run(None, feed)
        ts.append(1e3 * (time.perf_counter() - t))
    return np.array(ts)


def save_atomic(obj, path: Path | str) -> None:
    """torch.save to `path` through a temporary file and a rename (no half-written checkpoint on a kill)."""
    import torch  # heavy: only the training commands load it

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
