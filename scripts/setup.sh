#!/usr/bin/env bash
# One idempotent setup for a fresh Debian machine: system packages, ONNX Runtime library, Python toolkit.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/setup-system.sh"
bash "$here/setup-ort.sh"
bash "$here/setup-python.sh"
for extra in "$here"/setup.d/*.sh; do
  [ -f "$extra" ] && bash "$extra"
done
if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found. Install the Rust toolchain (rustup, stable >= 1.85) and rerun." >&2
  exit 1
fi
echo "setup: done"
