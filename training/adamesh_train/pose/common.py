"""Shared helpers: logging, torch threads, resumable checkpoints."""
from __future__ import annotations

import os
import time
from pathlib import Path

import torch


def log(msg):
    print(f"{time.strftime('%H:%M:%S')} {msg}", flush=True)


def one_thread():
    torch.set_num_threads(1)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass


def save_atomic(obj, path: Path | str):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)
