#!/usr/bin/env bash
# Installs the ONNX Runtime shared library from the PyPI wheel into .deps/onnxruntime (project-local).
# ort is built with load-dynamic: the runtime finds the library by ADAMESH_ORT_DYLIB / ORT_DYLIB_PATH,
# then this folder, then the system loader path. Idempotent.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
ver=${ORT_VERSION:-1.32.0}
dest="$root/.deps/onnxruntime"
lib=$(ls "$dest"/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n1 || true)
if [ -n "$lib" ] && [ -f "$dest/.version" ] && [ "$(cat "$dest/.version")" = "$ver" ]; then
  echo "setup-ort: $lib present"
  exit 0
fi
rm -rf "$dest"
mkdir -p "$dest"
python3 -m pip install -q --disable-pip-version-check --no-deps --target "$dest" "onnxruntime==$ver"
echo "$ver" > "$dest/.version"
lib=$(ls "$dest"/onnxruntime/capi/libonnxruntime.so.* | head -n1)
echo "setup-ort: installed $lib"
