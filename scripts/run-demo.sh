#!/usr/bin/env bash
# The main job on the bundled default: sets up, builds, and animates the bundled speech clip with the shipped
# models. With a microphone and a display it then runs live; without them it renders to files and says where.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
cargo build --release --locked
bin=target/release/adamesh
mkdir -p out
"$bin" doctor || true
"$bin" render assets/demo/demo.wav -o out/demo.jsonl --video out/demo.mp4
"$bin" render assets/demo/demo.wav -o out/demo.csv --quiet
echo "demo: animation of assets/demo/demo.wav written to out/demo.jsonl, out/demo.csv (LiveLink Face layout) and out/demo.mp4 (avatar video with the audio)"
if [ -n "${DISPLAY:-}${WAYLAND_DISPLAY:-}" ] && "$bin" devices 2>/dev/null | grep -q '^\*'; then
  echo "demo: microphone and display found: running live (Ctrl-C to stop)"
  exec "$bin" live --stats -o out/live.jsonl
else
  echo "demo: no microphone or no display: rendered to files only (see out/)"
fi
