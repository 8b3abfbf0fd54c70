"""The project's tensor container: profiles, the pose style database, the expression base weights and the golden
vectors. A safetensors file (https://huggingface.co/docs/safetensors) with checksums and the project's meta in
its `__metadata__`, mirrored by src/container.rs. safetensors metadata maps strings to strings (and the
library writes several keys in no fixed order), so everything is one key holding a JSON object (keys sorted),
which keeps files byte-for-byte reproducible:

    __metadata__ = {"adamesh": JSON of {
        "format": "adamesh-profile",      # FORMAT
        "version": 2,                     # VERSION (1 was the AMPROF layout)
        "meta": {...},                    # the file's meta (any JSON values)
        "data_sha256": "<hex>",           # sha256 of the whole data section (the bytes after the header)
        "tensor_sha256": {name: "<hex>"}, # sha256 of each tensor's bytes
    }}

dtypes: F32 (float32), I64 (int64), U8 (raw bytes, shape [nbytes]); all little-endian. Writing: uint8 arrays and
bytes are U8, other integers and booleans I64, everything else F32. Readers check the safetensors layout (the
safetensors library: tensors within the file, contiguous, not overlapping), the format and version, the data
checksum and every tensor's checksum; any mismatch is a ContainerError. Unknown tensor names are to be ignored.

Files in the old AMPROF layout (version 1: magic b"AMPROF\\x00\\x01", u64 header length, JSON header, raw data)
are still read, with a warning, for one release; convert them with

    python -m adamesh_train.container convert OLD NEW [--sha OLD_SHA=NEW_SHA ...]

(`--sha` rewrites meta values that name a converted file by its sha256, e.g. a profile's `pose_db_sha256`).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys
import warnings
from pathlib import Path

import numpy as np
import safetensors.numpy

METADATA_KEY = "adamesh"
FORMAT = "adamesh-profile"
VERSION = 2
LEGACY_MAGIC = b"AMPROF\x00\x01"
LEGACY_VERSION = 1
_LEGACY_DT = {"f32": np.dtype("<f4"), "i64": np.dtype("<i8"), "u8": np.dtype("u1")}
# Largest safetensors header accepted (the safetensors library's own limit is 100 MB).
_MAX_HEADER = 64 << 20


class ContainerError(ValueError):
    pass


def _canonical(t) -> np.ndarray:
    """The array as stored: uint8 / bytes -> U8, other integers and bool -> int64, anything else -> float32."""
    if isinstance(t, (bytes, bytearray, memoryview)):
        return np.frombuffer(bytes(t), dtype=np.uint8)
    a = np.asarray(t)
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_:
        return np.ascontiguousarray(a, dtype="<i8")
    return np.ascontiguousarray(a, dtype="<f4")


def _data_section(raw: bytes) -> tuple[int, bytes]:
    (n,) = struct.unpack("<Q", raw[:8])
    return n, raw[8 + n:]


def to_bytes(tensors: dict, meta: dict) -> bytes:
    """Serialises a container (safetensors layout, checksums in `__metadata__`)."""
    arrays = {name: _canonical(t) for name, t in tensors.items()}
    info = {"format": FORMAT, "version": VERSION, "meta": meta, "data_sha256": "",
            "tensor_sha256": {k: hashlib.sha256(a.tobytes()).hexdigest() for k, a in arrays.items()}}
    # The data section does not depend on the header, so its checksum comes from a first serialisation.
    _, data = _data_section(safetensors.numpy.save(arrays, metadata={METADATA_KEY: "{}"}))
    info["data_sha256"] = hashlib.sha256(data).hexdigest()
    return safetensors.numpy.save(arrays, metadata={METADATA_KEY: json.dumps(info, sort_keys=True)})


def write_container(path: Path | str, tensors: dict, meta: dict) -> None:
    """Writes atomically (temporary file + rename)."""
    tmp = Path(str(path) + ".tmp")
    tmp.write_bytes(to_bytes(tensors, meta))
    tmp.replace(path)


def is_legacy(raw: bytes) -> bool:
    return raw[:8] == LEGACY_MAGIC


def parse(raw: bytes, label: str = "<bytes>") -> tuple[dict[str, np.ndarray], dict]:
    """Tensors and meta of a container in memory; `label` names it in errors."""
    if is_legacy(raw):
        warnings.warn(f"{label} is in the old AMPROF container format (read for this release only); convert it: "
                      f"python -m adamesh_train.container convert {label} NEW", DeprecationWarning, stacklevel=3)
        return _parse_legacy(raw, label)
    if len(raw) < 8:
        raise ContainerError(f"{label}: not an AdaMesh container (too short)")
    (n,) = struct.unpack("<Q", raw[:8])
    if n > _MAX_HEADER or 8 + n > len(raw):
        raise ContainerError(f"{label}: not an AdaMesh container (truncated or oversized safetensors header; "
                             "expected a .profile / .amdb file)")
    try:
        header = json.loads(raw[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ContainerError(f"{label}: unreadable safetensors header: {e}") from None
    md = header.get("__metadata__") if isinstance(header, dict) else None
    try:
        info = json.loads(md[METADATA_KEY]) if isinstance(md, dict) and METADATA_KEY in md else {}
    except json.JSONDecodeError as e:
        raise ContainerError(f"{label}: unreadable `{METADATA_KEY}` metadata: {e}") from None
    if not isinstance(info, dict) or info.get("format") != FORMAT or info.get("version") != VERSION:
        got = (info.get("format"), info.get("version")) if isinstance(info, dict) else (None, None)
        raise ContainerError(f"{label}: format {got[0]!r} version {got[1]!r}, expected {FORMAT} {VERSION} "
                             "(not an AdaMesh container?)")
    try:
        arrays = safetensors.numpy.load(raw)
    except Exception as e:  # the library raises its own SafetensorError for any layout problem
        raise ContainerError(f"{label}: invalid safetensors layout: {e}") from None
    if hashlib.sha256(raw[8 + n:]).hexdigest() != info.get("data_sha256"):
        raise ContainerError(f"{label}: data checksum mismatch (corrupt or truncated file)")
    sums, meta = info.get("tensor_sha256"), info.get("meta")
    if not isinstance(meta, dict) or not isinstance(sums, dict):
        raise ContainerError(f"{label}: `meta` and `tensor_sha256` must be JSON objects")
    out = {}
    for name, a in arrays.items():
        if a.dtype not in (np.dtype("<f4"), np.dtype("<i8"), np.dtype("u1")):
            raise ContainerError(f"{label}: tensor {name} has unsupported dtype {a.dtype}")
        if sums.get(name) != hashlib.sha256(a.tobytes()).hexdigest():
            raise ContainerError(f"{label}: tensor {name} checksum mismatch")
        out[name] = a
    return out, meta


def _parse_legacy(raw: bytes, label: str) -> tuple[dict[str, np.ndarray], dict]:
    if len(raw) < 16:
        raise ContainerError(f"{label}: truncated header")
    (hl,) = struct.unpack("<Q", raw[8:16])
    if 16 + hl > len(raw):
        raise ContainerError(f"{label}: truncated header")
    try:
        header = json.loads(raw[16:16 + hl].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ContainerError(f"{label}: unreadable header: {e}") from None
    if header.get("format") != FORMAT or header.get("version") != LEGACY_VERSION:
        raise ContainerError(f"{label}: format {header.get('format')!r} version {header.get('version')!r}, "
                             f"expected {FORMAT} {LEGACY_VERSION}")
    data = raw[16 + hl:]
    if hashlib.sha256(data).hexdigest() != header.get("data_sha256"):
        raise ContainerError(f"{label}: data checksum mismatch (corrupt or truncated)")
    out = {}
    for name, e in header["tensors"].items():
        dt = _LEGACY_DT.get(e["dtype"])
        if dt is None:
            raise ContainerError(f"{label}: tensor {name} has unknown dtype {e['dtype']!r}")
        o, n = int(e["offset"]), int(e["nbytes"])
        if o < 0 or n < 0 or o + n > len(data):
            raise ContainerError(f"{label}: tensor {name} lies outside the data section")
        b = data[o:o + n]
        if hashlib.sha256(b).hexdigest() != e["sha256"]:
            raise ContainerError(f"{label}: tensor {name} checksum mismatch")
        if int(np.prod(e["shape"], dtype=np.int64)) * dt.itemsize != n:
            raise ContainerError(f"{label}: tensor {name} size does not match its shape")
        out[name] = np.frombuffer(b, dtype=dt).reshape(e["shape"]).copy()
    return out, header["meta"]


def read_container(path: Path | str) -> tuple[dict[str, np.ndarray], dict]:
    """Tensors (name -> array) and meta of a container file; every checksum verified."""
    return parse(Path(path).read_bytes(), str(path))


def _replace_shas(v, shas: dict[str, str]):
    if isinstance(v, str):
        return shas.get(v, v)
    if isinstance(v, list):
        return [_replace_shas(x, shas) for x in v]
    if isinstance(v, dict):
        return {k: _replace_shas(x, shas) for k, x in v.items()}
    return v


def convert(old: Path | str, new: Path | str, shas: dict[str, str] | None = None) -> str:
    """Rewrites a container (AMPROF or current) in the current layout, same tensors and meta (string values
    equal to a key of `shas` replaced by its value). Returns the new file's sha256."""
    raw = Path(old).read_bytes()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        tensors, meta = parse(raw, str(old))
    write_container(new, tensors, _replace_shas(meta, shas or {}))
    return hashlib.sha256(Path(new).read_bytes()).hexdigest()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m adamesh_train.container", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convert", help="rewrite a container (e.g. an old AMPROF file) in the current format")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path, help="may equal OLD (written atomically)")
    c.add_argument("--sha", action="append", default=[], metavar="OLD_SHA=NEW_SHA",
                   help="replace meta values naming a file by this sha256 (repeatable)")
    a = ap.parse_args(argv)
    shas = {}
    for spec in a.sha:
        k, sep, v = spec.partition("=")
        if not sep or len(k) != 64 or len(v) != 64:
            ap.error(f"--sha {spec!r}: expected OLD_SHA=NEW_SHA (64 hex digits each)")
        shas[k.lower()] = v.lower()
    before = hashlib.sha256(a.old.read_bytes()).hexdigest()
    after = convert(a.old, a.new, shas)
    print(f"{a.old} ({before}) -> {a.new} ({after}, {a.new.stat().st_size} bytes)", file=sys.stderr)
    print(after)


if __name__ == "__main__":
    main()
