"""Container format (container.py, used for profiles): u8 tensors, round trip, the safetensors layout, every
checksum / layout error, reading the old AMPROF layout and converting it."""
from __future__ import annotations

import hashlib
import json
import struct

import numpy as np
import pytest
import safetensors.numpy

from adamesh_train import container
from adamesh_train.container import ContainerError, convert, read_container, write_container
from adamesh_train.expression.profile import ProfileError, read_profile, write_profile


def _tensors():
    rng = np.random.default_rng(0)
    blob = bytes(rng.integers(0, 256, 1001, dtype=np.uint8))  # odd length: the next tensor needs padding
    return {"expression_model": blob, "identity": rng.standard_normal(128).astype(np.float32),
            "style": rng.standard_normal(128).astype(np.float32),
            "style_sequence": rng.random((7, 52)).astype(np.float32), "n": np.array([1, -2], np.int64)}, blob


META = {"name": "me", "base_model_sha256": "0" * 64, "nested": {"a": [1, 2.5, None]}, "count": 3}


def _write(tmp_path, name="a.profile"):
    t, blob = _tensors()
    p = tmp_path / name
    write_profile(p, t, META)
    return p, t, blob


def _split(raw: bytes):
    (n,) = struct.unpack("<Q", raw[:8])
    return json.loads(raw[8:8 + n]), raw[8 + n:]


def _join(header: dict, data: bytes) -> bytes:
    h = json.dumps(header).encode()
    h += b" " * ((-len(h)) % 8)
    return struct.pack("<Q", len(h)) + h + data


def _legacy_bytes(tensors: dict, meta: dict) -> bytes:
    """The old AMPROF layout, written here independently of the reader."""
    entries, data = {}, b""
    for name in sorted(tensors):
        a = container._canonical(tensors[name])
        code = {"uint8": "u8", "int64": "i64", "float32": "f32"}[str(a.dtype)]
        data += b"\x00" * ((-len(data)) % 8)
        b = a.tobytes()
        entries[name] = {"dtype": code, "shape": list(a.shape), "offset": len(data), "nbytes": len(b),
                         "sha256": hashlib.sha256(b).hexdigest()}
        data += b
    h = json.dumps({"format": "adamesh-profile", "version": 1, "meta": meta, "tensors": entries,
                    "data_sha256": hashlib.sha256(data).hexdigest()}, sort_keys=True).encode()
    return container.LEGACY_MAGIC + struct.pack("<Q", len(h)) + h + data


def test_u8_round_trip_and_layout(tmp_path):
    p, t, blob = _write(tmp_path)
    back, meta = read_profile(p)
    assert meta == META and set(back) == set(t)
    assert back["expression_model"].dtype == np.uint8 and back["expression_model"].tobytes() == blob
    for k in ("identity", "style", "style_sequence", "n"):
        assert np.array_equal(back[k], t[k]) and back[k].dtype == t[k].dtype
    raw = p.read_bytes()
    header, data = _split(raw)
    assert list(header["__metadata__"]) == ["adamesh"]  # one string value: the header is reproducible
    md = json.loads(header["__metadata__"]["adamesh"])
    assert md["format"] == "adamesh-profile" and md["version"] == 2
    assert md["meta"] == META
    e = header["expression_model"]
    assert e["dtype"] == "U8" and e["shape"] == [len(blob)]
    a, b = e["data_offsets"]
    assert data[a:b] == blob  # raw bytes, readable without numpy
    assert md["tensor_sha256"]["expression_model"] == hashlib.sha256(blob).hexdigest()
    assert hashlib.sha256(data).hexdigest() == md["data_sha256"]
    # a plain safetensors reader sees the same tensors
    plain = safetensors.numpy.load(raw)
    assert np.array_equal(plain["style_sequence"], t["style_sequence"])
    assert ProfileError is ContainerError and read_profile is read_container and write_profile is write_container


def test_checksum_and_layout_errors(tmp_path):
    p, _, _ = _write(tmp_path)
    raw = p.read_bytes()
    header, data = _split(raw)
    bad = tmp_path / "bad.profile"

    def edit(f):
        """The header with its adamesh metadata changed by f (a dict -> None)."""
        h = json.loads(json.dumps(header))
        md = json.loads(h["__metadata__"]["adamesh"]); f(md)
        h["__metadata__"]["adamesh"] = json.dumps(md, sort_keys=True)
        return h

    def expect(b: bytes, match: str):
        bad.write_bytes(b)
        with pytest.raises(ContainerError, match=match):
            read_container(bad)

    # a flipped byte inside the embedded model: the data checksum fails
    a, _ = header["expression_model"]["data_offsets"]
    d = bytearray(data); d[a + 10] ^= 0xFF
    expect(_join(header, bytes(d)), "data checksum")
    # ... and with the data checksum recomputed, the tensor's own checksum still catches it
    h2 = edit(lambda m: m.update(data_sha256=hashlib.sha256(bytes(d)).hexdigest()))
    expect(_join(h2, bytes(d)), "expression_model checksum")
    # truncated file: the tensors no longer fit (the safetensors layout check)
    expect(raw[:-100], "layout")
    expect(raw[:20], "truncated or oversized")
    expect(raw[:5], "too short")
    # not a container at all, another format / version
    expect(b"PK\x03\x04" + raw[4:], "not an AdaMesh container")
    expect(_join(edit(lambda m: m.update(version=1)), data), "version 1, expected adamesh-profile 2")
    h3b = json.loads(json.dumps(header)); del h3b["__metadata__"]
    expect(_join(h3b, data), "format None")  # a plain safetensors file
    # a tensor whose extent lies outside the file, or overlaps another (aliasing): refused by safetensors
    h6 = json.loads(json.dumps(header)); h6["style"]["data_offsets"] = [len(data) - 4, len(data) + 508]
    expect(_join(h6, data), "layout")
    h7 = json.loads(json.dumps(header)); h7["style"]["data_offsets"] = h7["identity"]["data_offsets"]
    expect(_join(h7, data), "layout")
    # shape that does not match the extent
    h5 = json.loads(json.dumps(header)); h5["identity"]["shape"] = [64]
    expect(_join(h5, data), "layout")
    # unsupported dtype (a valid safetensors file, but not one of F32 / I64 / U8)
    h8 = json.loads(json.dumps(header)); h8["identity"]["dtype"] = "F16"; h8["identity"]["shape"] = [256]
    expect(_join(h8, data), "unsupported dtype")
    # unreadable meta
    h9 = json.loads(json.dumps(header)); h9["__metadata__"]["adamesh"] = "{"
    expect(_join(h9, data), "unreadable `adamesh` metadata")
    expect(_join(edit(lambda m: m.update(meta=[1])), data), "must be JSON objects")
    read_container(p)  # the unmodified file still reads


def test_legacy_amprof_is_read_with_a_warning_and_converted(tmp_path):
    t, blob = _tensors()
    old = tmp_path / "old.profile"
    old.write_bytes(_legacy_bytes(t, META))
    with pytest.warns(DeprecationWarning, match="old AMPROF container format.*adamesh_train.container convert"):
        back, meta = read_container(old)
    assert meta == META and back["expression_model"].tobytes() == blob
    # a corrupt legacy file is still an error
    raw = bytearray(old.read_bytes()); raw[-1] ^= 1
    (tmp_path / "bad.profile").write_bytes(bytes(raw))
    with pytest.warns(DeprecationWarning), pytest.raises(ContainerError, match="checksum"):
        read_container(tmp_path / "bad.profile")
    # convert (in place), rewriting a sha that names another converted file
    old_sha, new_sha = "0" * 64, "1" * 64
    container.main(["convert", str(old), str(old), "--sha", f"{old_sha}={new_sha}"])
    assert not container.is_legacy(old.read_bytes())
    back2, meta2 = read_container(old)
    assert meta2 == {**META, "base_model_sha256": new_sha}
    assert set(back2) == set(back) and all(np.array_equal(back2[k], back[k]) for k in back)
    # converting a current file again is byte-identical (deterministic layout)
    again = tmp_path / "again.profile"
    assert convert(old, again) == hashlib.sha256(old.read_bytes()).hexdigest()
    with pytest.raises(SystemExit):
        container.main(["convert", str(old), str(again), "--sha", "abc"])
