#!/usr/bin/env bash
# The latency harness: real cpal capture from the virtual microphone playing a speech file in real time,
# `adamesh live` (release build), at 40 and 80 ms lookahead. Prints capture->ready p50/p99, shown latency,
# jitter, held/late/dropped frames, worker CPU share, peak RSS, time to first frame and the per-stage breakdown
# (resample, encoder front-end / context, expression, Pose GPT, VQ decode, ONNX Runtime overhead, block wait,
# pickup), from the run's report.
#
#   bash scripts/latency-bench.sh [--viewer] [--minutes N] [--block-ms MS] [--lookaheads "40 80"] [MODELS_DIR] [SPEECH.wav]
#
#   out/bench/report-40.json, report-80.json    headless runs (always, unless --lookaheads says otherwise)
#   --viewer         also a run at 40 ms with the avatar window on, under Xvfb on lavapipe (the CPU rasterizer):
#                    out/bench/report-40-viewer.json
#   --minutes N      also a long run at 40 ms (the speech looped for N minutes, headless): the report with one
#                    row per minute (capture->ready p50/p99, late/held, worker CPU, RSS) in
#                    out/bench/report-40-long.json, a table, and whether latency and memory stayed flat
#   --block-ms MS    the capture block asked of the device (default: the config's audio.block_ms, 5 ms)
#
# MODELS_DIR defaults to models/ when it has a manifest, else the random-weight test fixtures (said loudly).
# Say the machine's load (printed first) beside every figure: the numbers are only comparable on an idle machine.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
viewer=0
minutes=0
block=()
lookaheads="40 80"
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --viewer) viewer=1 ;;
    --minutes) minutes=$2; shift ;;
    --block-ms) block=(--block-ms "$2"); shift ;;
    --lookaheads) lookaheads=$2; shift ;;
    -h|--help) sed -n 2,20p "$0"; exit 0 ;;
    *) args+=("$1") ;;
  esac
  shift
done
case "$minutes" in
  ''|*[!0-9]*) echo "latency-bench: --minutes needs a whole number" >&2; exit 2 ;;
esac
models=${args[0]:-models}
speech=${args[1]:-assets/demo/demo.wav}
if [ ! -f "$models/manifest.toml" ]; then
  echo "NOTE: no $models/manifest.toml: measuring with the RANDOM-WEIGHT TEST FIXTURES in tests/fixtures/models"
  models=tests/fixtures/models
fi
echo "load: $(uptime)"
cargo build --release --locked -q
bin=$root/target/release/adamesh
out=$root/out/bench
mkdir -p "$out"
secs=$(soxi -D "$speech")

summarise() { # REPORT NAME RSS_KB
  python3 - "$1" "$2" "$3" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
name, rss = sys.argv[2], int(sys.argv[3] or 0)
floor = r['algorithmic_latency_ms']
print(f"{name}: capture->ready p50 {r['ready_p50_ms']:.1f} p99 {r['ready_p99_ms']:.1f} ms "
      f"({r['ready_p99_ms'] / floor:.2f} x the {floor:.0f} ms algorithmic floor; compute p99 {r['compute_p99_ms']:.1f}); "
      f"shown p99 {r['display_p99_ms']:.1f} ms; jitter p99 {r['jitter_p99_ms']:.2f} ms; "
      f"frames {r['frames_from_worker']} computed, {r['frames_shown']} shown, held {r['held']}, late {r['late']}, "
      f"dropped {r['dropped']}; audio dropped {r['audio_dropped_full'] + r['audio_dropped_backlog']}; "
      f"worker {100 * r['worker_cpu_share']:.1f}% of a core; peak RSS {rss / 1024:.0f} MB; "
      f"first frame {r['first_frame_seconds']:.2f} s after start (models ready {r['models_ready_seconds']:.2f} s, "
      f"first audio callback {r['first_audio_seconds']:.2f} s); "
      f"capture block {r['block_period_ms'] or 0:.1f} ms, {r['xruns']} xruns")
st = r['stages']
cells = [f"{k} {v['p50_ms']:.2f}/{v['p99_ms']:.2f}" for k, v in st.items() if v['p50_ms'] is not None]
print(f"{name}: stages p50/p99 ms: " + "; ".join(cells))
rows = r.get('intervals') or []
if rows:
    print("| minute end (s) | frames | ready p50 ms | ready p99 ms | compute p99 ms | late | held | worker % | RSS MB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for x in rows:
        f = lambda v: '-' if v is None else f"{v:.1f}"
        print(f"| {x['end_seconds']:.0f} | {x['frames']} | {f(x['ready_p50_ms'])} | {f(x['ready_p99_ms'])} | "
              f"{f(x['compute_p99_ms'])} | {x['late']} | {x['held']} | {100 * x['worker_cpu_share']:.1f} | "
              f"{f(x['rss_mb'])} |")
    # The first minute holds the start-up; the last row may be a partial minute.
    full = [x for x in rows if x['frames'] > 0][1:]
    p99 = [x['ready_p99_ms'] for x in full if x['ready_p99_ms'] is not None]
    rss = [x['rss_mb'] for x in full if x['rss_mb'] is not None]
    if len(p99) < 2 or len(rss) < 2:
        print(f"{name}: too short to say whether latency and memory stay flat (needs 3 minutes or more)")
    else:
        flat_latency = max(p99) - min(p99) <= 5.0
        flat_memory = max(rss) - min(rss) <= 10.0
        print(f"{name}: after the first minute: ready p99 {min(p99):.1f}..{max(p99):.1f} ms "
              f"({'flat' if flat_latency else 'NOT flat'}: spread <= 5 ms), RSS {min(rss):.1f}..{max(rss):.1f} MB "
              f"({'flat' if flat_memory else 'NOT flat'}: spread <= 10 MB)")
PY
}

# One run on the virtual microphone: NAME LOOKAHEAD SECONDS REPEATS [extra live args...]
run_vmic() {
  local name=$1 la=$2 dur=$3 repeats=$4
  shift 4
  export VMIC_DIR
  VMIC_DIR=$(mktemp -d)
  export VMIC_RAW=$VMIC_DIR/mic.raw
  sox "$speech" -t raw -e signed -b 16 -r 16000 -c 1 "$VMIC_RAW" repeat "$repeats"
  eval "$(bash scripts/vmic/start.sh | sed 's/^/export /')"
  echo "$name: load before the run: $(uptime)"
  /usr/bin/time -v "$bin" --models "$models" --lookahead-ms "$la" "${block[@]}" live --device wavmic --rate 16000 \
    --channels 1 --format i16 -o "$out/live-$name.jsonl" --duration "$dur" --report "$out/report-$name.json" "$@" \
    2> "$out/stderr-$name.txt" || { cat "$out/stderr-$name.txt"; bash scripts/vmic/stop.sh; exit 1; }
  bash scripts/vmic/stop.sh
  rm -rf "$VMIC_DIR"
  summarise "$out/report-$name.json" "lookahead $la ms ($name)" \
    "$(grep "Maximum resident" "$out/stderr-$name.txt" | awk '{print $6}')"
}

dur=$(python3 -c "print(round($secs + 3.5, 1))")
for la in $lookaheads; do
  run_vmic "$la" "$la" "$dur" 0 --headless
done

if [ "$viewer" = 1 ]; then
  # The window on a virtual X display, drawn by lavapipe (Mesa's CPU Vulkan driver) on these CPUs.
  n=$(for n in $(seq 90 139); do [ -e "/tmp/.X$n-lock" ] || { echo "$n"; break; }; done)
  Xvfb ":$n" -screen 0 800x600x24 -nolisten tcp >/dev/null 2>&1 &
  xpid=$!
  trap 'kill "$xpid" 2>/dev/null || true' EXIT
  for _ in $(seq 100); do [ -S "/tmp/.X11-unix/X$n" ] && break; sleep 0.05; done
  DISPLAY=":$n" run_vmic 40-viewer 40 "$dur" 0
  grep -h "^window:" "$out/stderr-40-viewer.txt" || true
  kill "$xpid" 2>/dev/null || true
  wait "$xpid" 2>/dev/null || true
  trap - EXIT
fi

if [ "$minutes" -gt 0 ]; then
  repeats=$(python3 -c "import math; print(math.ceil($minutes * 60 / $secs) + 1)")
  run_vmic 40-long 40 $((minutes * 60)) "$repeats" --headless --interval-seconds 60
fi
