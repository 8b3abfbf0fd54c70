"""Personal profile files: versioned, checksummed, no pickle, no code.

Layout (all little-endian):
    8 bytes  magic b"AMPROF\\x00\\x01"
    8 bytes  u64 header length H
    H bytes  UTF-8 JSON header: {"format": "adamesh-profile", "version": 1, "meta": {...},
             "tensors": {name: {"dtype": "f32"|"i64", "shape": [...], "offset": o, "nbytes": n, "sha256": hex}},
             "data_sha256": hex of the whole data section}
    data     the raw tensors, each at its offset (relative to the data section start), 8-byte aligned

A profile holds: `identity` [I] and `style` [S] (the vectors to feed the exported model's `identity` / `style`
inputs, i.e. offsets from its zero points), `style_sequence` [T, 52] (the reference track, 25 fps), and either the
MoLoRA tensors (`<layer>.lora.A<i>`, `.B<i>`, `.gate`) or nothing else (w/o adaptation). `meta` records the base
model's sha256, the encoder's sha256, the adaptation mode, ranks, loss and time.
"""
from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np

MAGIC = b"AMPROF\x00\x01"
FORMAT_VERSION = 1
_DT = {"f32": np.dtype("<f4"), "i64": np.dtype("<i8")}


class ProfileError(ValueError):
    pass


def write_profile(path: Path | str, tensors: dict[str, np.ndarray], meta: dict) -> None:
    entries, blobs, off = {}, [], 0
    for name in sorted(tensors):
        a = np.asarray(tensors[name])
        code = "i64" if np.issubdtype(a.dtype, np.integer) else "f32"
        b = np.ascontiguousarray(a, dtype=_DT[code]).tobytes()
        pad = (-off) % 8
        if pad:
            blobs.append(b"\x00" * pad)
            off += pad
        entries[name] = {"dtype": code, "shape": list(a.shape), "offset": off, "nbytes": len(b),
                         "sha256": hashlib.sha256(b).hexdigest()}
        blobs.append(b)
        off += len(b)
    data = b"".join(blobs)
    header = {"format": "adamesh-profile", "version": FORMAT_VERSION, "meta": meta, "tensors": entries,
              "data_sha256": hashlib.sha256(data).hexdigest()}
    h = json.dumps(header, sort_keys=True).encode("utf-8")
    tmp = Path(str(path) + ".tmp")
    with open(tmp, "wb") as f:
        f.write(MAGIC + struct.pack("<Q", len(h)) + h + data)
    tmp.replace(path)


def read_profile(path: Path | str) -> tuple[dict[str, np.ndarray], dict]:
    raw = Path(path).read_bytes()
    if len(raw) < 16 or raw[:8] != MAGIC:
        raise ProfileError(f"{path}: not an AdaMesh profile (bad magic)")
    (hl,) = struct.unpack("<Q", raw[8:16])
    if 16 + hl > len(raw):
        raise ProfileError(f"{path}: truncated header")
    try:
        header = json.loads(raw[16:16 + hl].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProfileError(f"{path}: unreadable header: {e}") from None
    if header.get("format") != "adamesh-profile" or header.get("version") != FORMAT_VERSION:
        raise ProfileError(f"{path}: format {header.get('format')!r} version {header.get('version')!r}, "
                           f"expected adamesh-profile {FORMAT_VERSION}")
    data = raw[16 + hl:]
    if hashlib.sha256(data).hexdigest() != header.get("data_sha256"):
        raise ProfileError(f"{path}: data checksum mismatch (corrupt or truncated)")
    out = {}
    for name, e in header["tensors"].items():
        dt = _DT.get(e["dtype"])
        if dt is None:
            raise ProfileError(f"{path}: tensor {name} has unknown dtype {e['dtype']!r}")
        o, n = int(e["offset"]), int(e["nbytes"])
        b = data[o:o + n]
        if len(b) != n or hashlib.sha256(b).hexdigest() != e["sha256"]:
            raise ProfileError(f"{path}: tensor {name} checksum mismatch")
        a = np.frombuffer(b, dtype=dt).reshape(e["shape"]).copy()
        if int(np.prod(e["shape"])) * dt.itemsize != n:
            raise ProfileError(f"{path}: tensor {name} size does not match its shape")
        out[name] = a
    return out, header["meta"]
