"""Probe an ONNX Runtime shared library for what ort's `training` feature needs (ort 2.0.0-rc.15, api-31):
1. the C entry point `OrtGetApiBase` exported (ort's load-dynamic dlsyms it),
2. version >= 1.31 (ort rc.15 with api-31 refuses older libraries: LoadError::BadVersion),
3. `OrtApi::GetTrainingApi(31)` non-null (null: "Training is not enabled in this build of ONNX Runtime.").

OrtApi slot numbers (OrtApi is a table of function pointers, C header order): GetTrainingApi = 219,
GetBuildInfoString = 254; the second is called first to check the table layout.
Usage: python ort_probe.py LIB [LIB ...]   (prints one JSON line per library)
"""
import ctypes
import json
import sys

API, SLOT_TRAINING, SLOT_BUILD_INFO = 31, 219, 254


def probe(path: str) -> dict:
    out = {"library": path}
    try:
        lib = ctypes.CDLL(path)
    except OSError as e:
        return {**out, "error": f"dlopen: {e}"}
    try:
        fn = lib.OrtGetApiBase
    except AttributeError:
        return {**out, "OrtGetApiBase": False, "verdict": "no C API exported: ort load-dynamic fails (MissingApi)"}
    fn.restype = ctypes.POINTER(ctypes.c_void_p * 2)
    base = fn().contents
    version = ctypes.CFUNCTYPE(ctypes.c_char_p)(base[1])().decode()
    out.update({"OrtGetApiBase": True, "version": version})
    if int(version.split(".")[1]) < API:
        return {**out, "verdict": f"version {version} < 1.{API}: ort rc.15 api-31 refuses it (BadVersion)"}
    api = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint32)(base[0])(API)
    table = ctypes.cast(api, ctypes.POINTER(ctypes.c_void_p))
    info = ctypes.CFUNCTYPE(ctypes.c_char_p)(table[SLOT_BUILD_INFO])()
    if not info or not info.startswith(b"ORT Build Info"):
        return {**out, "error": "OrtApi layout not as expected (GetBuildInfoString slot)"}
    training = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint32)(table[SLOT_TRAINING])(API)
    out.update({"build_info": info.decode(), "GetTrainingApi": bool(training)})
    out["verdict"] = "training API available" if training else "GetTrainingApi returns null: not a training build"
    return out


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(probe(p)))
