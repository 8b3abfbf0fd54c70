#!/usr/bin/env bash
# Capture start per audio host: `adamesh devices --probe` on the virtual microphone, a fresh PulseAudio daemon
# per run, RUNS runs per host and device: open time, first callback after the open, frames per callback,
# median and largest gap between callbacks, xruns; medians over the runs (and the spread of the first callback).
#
#   bash scripts/capture-start-bench.sh [--runs N] [--seconds S] [--block-ms MS] [--idle-sink]
#
#   the devices: ALSA `wavmic` (the harness's virtual mic: file plugin over the `pulse` plugin), ALSA `pulse`,
#   and the PulseAudio host's default source (the null sink's monitor)
#   --idle-sink   the daemon without its keep-awake loopback (VMIC_KEEP_AWAKE=0; see scripts/vmic/vmic.pa.in):
#                 the null sink idles at 2 s blocks, as the harness did before issue 19
#
# ADAMESH_BIN=PATH uses that binary instead of building target/release/adamesh.
# Say the machine's load (printed first) beside every figure.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
runs=5
seconds=2
block=()
awake=1
while [ $# -gt 0 ]; do
  case "$1" in
    --runs) runs=$2; shift ;;
    --seconds) seconds=$2; shift ;;
    --block-ms) block=(--block-ms "$2"); shift ;;
    --idle-sink) awake=0 ;;
    -h|--help) sed -n 2,14p "$0"; exit 0 ;;
    *) echo "capture-start-bench: unknown argument $1" >&2; exit 2 ;;
  esac
  shift
done
echo "load: $(uptime)"
if [ -n "${ADAMESH_BIN:-}" ]; then
  bin=$ADAMESH_BIN
else
  cargo build --release --locked -q
  bin=$root/target/release/adamesh
fi
out=$root/out/bench
mkdir -p "$out"
log=$out/capture-start.jsonl
: > "$log"
speech=assets/demo/demo.wav
for i in $(seq "$runs"); do
  for target in "alsa wavmic" "alsa pulse" "pulseaudio -"; do
    read -r host device <<< "$target"
    export VMIC_DIR
    VMIC_DIR=$(mktemp -d)
    export VMIC_RAW=$VMIC_DIR/mic.raw
    sox "$speech" -t raw -e signed -b 16 -r 16000 -c 1 "$VMIC_RAW"
    eval "$(VMIC_KEEP_AWAKE=$awake bash scripts/vmic/start.sh | sed 's/^/export /')"
    dev=()
    [ "$device" = - ] || dev=(--device "$device")
    # As the latency harness opens the virtual mic: 16 kHz mono i16.
    if ! "$bin" --audio-host "$host" "${block[@]}" devices --probe "${dev[@]}" --seconds "$seconds" --json \
      --rate 16000 --channels 1 --format i16 \
      >> "$log" 2> "$VMIC_DIR/err.txt"; then
      echo "run $i $host $device failed: $(cat "$VMIC_DIR/err.txt")" >&2
    fi
    bash scripts/vmic/stop.sh
    rm -rf "$VMIC_DIR"
  done
done
echo "load after: $(uptime)"
python3 - "$log" "$awake" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
awake = sys.argv[2] == "1"
print(f"capture start, {'keep-awake' if awake else 'idle'} null sink, medians over the runs:")
print("| host | device | runs | open ms | first callback ms (min-max) | frames per callback | gap p50 / max ms | xruns |")
print("|---|---|---|---|---|---|---|---|")
groups = {}
for r in rows:
    groups.setdefault((r["host"], r["device_id"]), []).append(r)
med = lambda v: statistics.median(v) if v else float("nan")
for (host, dev), rs in groups.items():
    first = [r["first_callback_ms"] for r in rs if r["first_callback_ms"] is not None]
    fpc = [r["frames_per_callback"] for r in rs if r["frames_per_callback"] is not None]
    p50 = [r["interval_p50_ms"] for r in rs if r["interval_p50_ms"] is not None]
    mx = [r["interval_max_ms"] for r in rs if r["interval_max_ms"] is not None]
    print(f"| {host} | {dev} | {len(rs)} | {med([r['open_ms'] for r in rs]):.1f} | "
          f"{med(first):.1f} ({min(first, default=float('nan')):.1f}-{max(first, default=float('nan')):.1f}) | "
          f"{med(fpc):.1f} | {med(p50):.2f} / {med(mx):.1f} | {sum(r['xruns'] for r in rs)} |")
PY
