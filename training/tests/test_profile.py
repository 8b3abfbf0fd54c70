"""Profile file format (expression/profile.py): u8 tensors, round trip, and every checksum / layout error."""
from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest

from adamesh_train.expression.profile import MAGIC, ProfileError, read_profile, write_profile


def _write(tmp_path, name="a.profile"):
    rng = np.random.default_rng(0)
    blob = bytes(rng.integers(0, 256, 1001, dtype=np.uint8))  # odd length: the next tensor needs padding
    t = {"expression_model": blob, "identity": rng.standard_normal(128).astype(np.float32),
         "style": rng.standard_normal(128).astype(np.float32),
         "style_sequence": rng.random((7, 52)).astype(np.float32), "n": np.array([1, -2], np.int64)}
    p = tmp_path / name
    write_profile(p, t, {"name": "me", "base_model_sha256": "0" * 64})
    return p, t, blob


def _split(raw: bytes):
    (hl,) = struct.unpack("<Q", raw[8:16])
    return json.loads(raw[16:16 + hl]), raw[16 + hl:]


def _join(header: dict, data: bytes) -> bytes:
    h = json.dumps(header, sort_keys=True).encode()
    return MAGIC + struct.pack("<Q", len(h)) + h + data


def test_u8_round_trip_and_layout(tmp_path):
    p, t, blob = _write(tmp_path)
    back, meta = read_profile(p)
    assert meta["name"] == "me" and set(back) == set(t)
    assert back["expression_model"].dtype == np.uint8 and back["expression_model"].tobytes() == blob
    for k in ("identity", "style", "style_sequence", "n"):
        assert np.array_equal(back[k], t[k]) and back[k].dtype == t[k].dtype
    header, data = _split(p.read_bytes())
    e = header["tensors"]["expression_model"]
    assert e["dtype"] == "u8" and e["shape"] == [len(blob)] and e["nbytes"] == len(blob)
    assert all(v["offset"] % 8 == 0 for v in header["tensors"].values())
    assert data[e["offset"]: e["offset"] + e["nbytes"]] == blob  # raw bytes, readable without numpy
    assert hashlib.sha256(blob).hexdigest() == e["sha256"]
    assert hashlib.sha256(data).hexdigest() == header["data_sha256"]


def test_checksum_and_layout_errors(tmp_path):
    p, _, _ = _write(tmp_path)
    raw = p.read_bytes()
    header, data = _split(raw)
    bad = tmp_path / "bad.profile"

    def expect(b: bytes, match: str):
        bad.write_bytes(b)
        with pytest.raises(ProfileError, match=match):
            read_profile(bad)

    # a flipped byte inside the embedded model: the data checksum fails
    e = header["tensors"]["expression_model"]
    d = bytearray(data); d[e["offset"] + 10] ^= 0xFF
    expect(_join(header, bytes(d)), "data checksum")
    # ... and with the data checksum recomputed, the tensor's own checksum still catches it
    h2 = json.loads(json.dumps(header)); h2["data_sha256"] = hashlib.sha256(bytes(d)).hexdigest()
    expect(_join(h2, bytes(d)), "expression_model checksum")
    # truncated file
    expect(raw[:-100], "checksum")
    expect(raw[:20], "truncated header")
    # bad magic, unknown version, unknown dtype
    expect(b"PK\x03\x04" + raw[4:], "magic")
    h3 = dict(header, version=99)
    expect(_join(h3, data), "version")
    h4 = json.loads(json.dumps(header)); h4["tensors"]["identity"]["dtype"] = "f16"
    expect(_join(h4, data), "unknown dtype")
    # shape that does not match nbytes
    h5 = json.loads(json.dumps(header)); h5["tensors"]["identity"]["shape"] = [64]
    expect(_join(h5, data), "does not match its shape")
    # offset outside the data section
    h6 = json.loads(json.dumps(header)); h6["tensors"]["style"]["offset"] = len(data)
    expect(_join(h6, data), "outside the data section")
