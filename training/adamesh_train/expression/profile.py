"""Personal profile files: versioned, checksummed, no pickle, no code.

Layout (all little-endian):
    8 bytes  magic b"AMPROF\\x00\\x01"
    8 bytes  u64 header length H
    H bytes  UTF-8 JSON header (keys sorted): {"format": "adamesh-profile", "version": 1, "meta": {...},
             "tensors": {name: {"dtype": "f32"|"i64"|"u8", "shape": [...], "offset": o, "nbytes": n,
             "sha256": hex}}, "data_sha256": hex of the whole data section}
    data     the raw tensors, each at its offset (relative to the data section start), 8-byte aligned (zero
             padding), in name order

dtypes: "f32" little-endian IEEE float32, "i64" little-endian int64, "u8" raw bytes (shape [nbytes]).
Readers must check: the magic, format and version, data_sha256 over the whole data section, and for every tensor
its sha256, offset + nbytes inside the data section and nbytes == prod(shape) * itemsize. Any mismatch is an
error (ProfileError here); unknown tensor names are to be ignored, unknown dtypes are an error.

Tensors of a profile made by `python -m adamesh_train.expression adapt`:
- `identity` f32 [I] (I = 128) and `style` f32 [S] (S = 128): the values to feed, as they are, to the
  `identity` [1, I] and `style` [1, S] inputs of the expression ONNX (the base models/expression.onnx *or* the
  profile's own `expression_model`). They are offsets from the base model's zero points (identity_ref /
  style_ref, the neutral training means stored inside the graph): zeros = the average neutral face.
- `style_sequence` f32 [T, 52]: the reference face track at 25 fps (ARKit order), for re-encoding / display.
- `expression_model` u8 [N]: the bytes of a complete ONNX file of the `expression` role with this profile's
  MoLoRA branches merged into the weights. It has the SAME inputs, outputs, metadata keys (context, lookahead,
  feature_dim, ...) and the SAME zero points as the base model, so the runtime loads it in place of the base
  expression model and still feeds `identity` / `style` from this profile. (Feeding zeros to it gives the
  adapted network's neutral-mean face, not the profile's.) Its metadata adds `profile` (the profile name) and
  `base_model_sha256`. It is byte-identical to `python -m adamesh_train.expression export --profile P` of the
  same checkpoint, version and description.
- the MoLoRA tensors (`<layer>.lora.A<i>`, `.B<i>`, `.gate`, f32) or, for mode "full", `weights.<name>` (f32):
  for the Python toolkit (`export --profile`, `evaluate --profile`); the runtime does not need them.

`meta`: name, base_weights_sha256 (hash of the torch base weights, see personalize.weights_sha256),
base_model_sha256 (sha256 of the base ONNX file the profile was made for, or null when adapt was not given one),
encoder_sha256 (the speech encoder ONNX whose features were used), expression_model_sha256 (sha256 of the
`expression_model` bytes), the adaptation report (mode, ranks, steps, seconds, loss), identity_dim, style_dim, fps.
"""
from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np

MAGIC = b"AMPROF\x00\x01"
FORMAT_VERSION = 1
_DT = {"f32": np.dtype("<f4"), "i64": np.dtype("<i8"), "u8": np.dtype("u1")}


class ProfileError(ValueError):
    pass


def write_profile(path: Path | str, tensors: dict[str, np.ndarray], meta: dict) -> None:
    entries, blobs, off = {}, [], 0
    for name in sorted(tensors):
        t = tensors[name]
        if isinstance(t, (bytes, bytearray, memoryview)):
            t = np.frombuffer(bytes(t), dtype=np.uint8)
        a = np.asarray(t)
        if a.dtype == np.uint8:
            code = "u8"
        elif np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_:
            code = "i64"
        else:
            code = "f32"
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
        if o < 0 or n < 0 or o + n > len(data):
            raise ProfileError(f"{path}: tensor {name} lies outside the data section")
        b = data[o:o + n]
        if hashlib.sha256(b).hexdigest() != e["sha256"]:
            raise ProfileError(f"{path}: tensor {name} checksum mismatch")
        if int(np.prod(e["shape"], dtype=np.int64)) * dt.itemsize != n:
            raise ProfileError(f"{path}: tensor {name} size does not match its shape")
        a = np.frombuffer(b, dtype=dt).reshape(e["shape"]).copy()
        out[name] = a
    return out, header["meta"]
