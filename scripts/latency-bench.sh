#!/usr/bin/env bash
# The latency harness: real cpal capture from the virtual microphone playing a speech file in real time,
# `adamesh live` (release build), at 40 and 80 ms lookahead. Prints capture->ready p50/p99, shown latency,
# jitter, held/late/dropped frames, worker CPU share, peak RSS and time to first frame, from the run's report.
#
#   bash scripts/latency-bench.sh [MODELS_DIR] [SPEECH.wav]
#
# MODELS_DIR defaults to models/ when it has a manifest, else the random-weight test fixtures (said loudly).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
models=${1:-models}
speech=${2:-assets/demo/demo.wav}
if [ ! -f "$models/manifest.toml" ]; then
  echo "NOTE: no $models/manifest.toml: measuring with the RANDOM-WEIGHT TEST FIXTURES in tests/fixtures/models"
  models=tests/fixtures/models
fi
cargo build --release --locked -q
bin=$root/target/release/adamesh
out=$root/out/bench
mkdir -p "$out"
secs=$(soxi -D "$speech")
dur=$(python3 -c "print(round($secs + 3.5, 1))")
for la in 40 80; do
  export VMIC_DIR
  VMIC_DIR=$(mktemp -d)
  export VMIC_RAW=$VMIC_DIR/mic.raw
  sox "$speech" -t raw -e signed -b 16 -r 16000 -c 1 "$VMIC_RAW"
  eval "$(bash scripts/vmic/start.sh | sed 's/^/export /')"
  /usr/bin/time -v "$bin" --models "$models" --lookahead-ms "$la" live --device wavmic --rate 16000 --channels 1 \
    --format i16 --headless -o "$out/live-$la.jsonl" --duration "$dur" --report "$out/report-$la.json" \
    2> "$out/stderr-$la.txt" || { cat "$out/stderr-$la.txt"; bash scripts/vmic/stop.sh; exit 1; }
  bash scripts/vmic/stop.sh
  rss=$(grep "Maximum resident" "$out/stderr-$la.txt" | awk '{print $6}')
  python3 - "$out/report-$la.json" "$la" "$rss" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
la, rss = sys.argv[2], int(sys.argv[3])
print(f"lookahead {la} ms: capture->ready p50 {r['ready_p50_ms']:.1f} p99 {r['ready_p99_ms']:.1f} ms "
      f"(algorithmic {r['algorithmic_latency_ms']:.0f}, compute p99 {r['compute_p99_ms']:.1f}); "
      f"shown p99 {r['display_p99_ms']:.1f} ms; jitter p99 {r['jitter_p99_ms']:.2f} ms; "
      f"frames {r['frames_from_worker']} computed, {r['frames_shown']} shown, held {r['held']}, late {r['late']}, "
      f"dropped {r['dropped']}; audio dropped {r['audio_dropped_full'] + r['audio_dropped_backlog']}; "
      f"worker {100 * r['worker_cpu_share']:.1f}% of a core; peak RSS {rss / 1024:.0f} MB; "
      f"first frame {r['first_frame_seconds']:.2f} s after start (models ready {r['models_ready_seconds']:.2f} s, "
      f"first audio callback {r['first_audio_seconds']:.2f} s)")
PY
done
