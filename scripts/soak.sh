#!/usr/bin/env bash
# A long live soak: real cpal capture from the virtual microphone playing a speech file looped for MINUTES,
# `adamesh live` (release build) with the bundled models, headless, JSONL output and --stats. Samples the process's
# RSS every 5 s and writes a report of memory and latency over time:
#   out/soak/soak.json   per-minute RSS, shown latency p50/p99, held and late frames; and the verdicts:
#                        flat memory (RSS growth after minute 1 under 10 MB), no drift (last minute's shown
#                        latency p50 within 5 ms of the second minute's), no late frames after the first second.
#   out/soak/soak.md     the same as a table.
#
#   bash scripts/soak.sh [MINUTES] [MODELS_DIR] [SPEECH.wav]        (default 30 minutes, models/, the demo clip)
#
# Run it on an idle machine and say so with the figures. Exits 1 when a verdict fails.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
minutes=${1:-30}
models=${2:-models}
speech=${3:-assets/demo/demo.wav}
case "$minutes" in
  ''|*[!0-9]*) echo "soak: MINUTES must be a whole number" >&2; exit 2 ;;
esac
cargo build --release --locked -q
bin=$root/target/release/adamesh
out=$root/out/soak
mkdir -p "$out"
secs=$(soxi -D "$speech")
repeats=$(python3 -c "import math; print(math.ceil($minutes * 60 / $secs) + 1)")
export VMIC_DIR
VMIC_DIR=$(mktemp -d)
export VMIC_RAW=$VMIC_DIR/mic.raw
sox "$speech" -t raw -e signed -b 16 -r 16000 -c 1 "$VMIC_RAW" repeat "$repeats"
eval "$(bash scripts/vmic/start.sh | sed 's/^/export /')"
trap 'bash scripts/vmic/stop.sh >/dev/null 2>&1 || true' EXIT
duration=$((minutes * 60))
"$bin" --models "$models" live --device wavmic --rate 16000 --channels 1 --format i16 --headless \
  -o "$out/live.jsonl" --duration "$duration" --report "$out/report.json" --stats 2> "$out/stderr.txt" &
pid=$!
start=$(date +%s.%N)
: > "$out/rss.tsv"
while kill -0 "$pid" 2>/dev/null; do
  rss=$(awk '/^VmRSS/ {print $2}' "/proc/$pid/status" 2>/dev/null || true)
  [ -n "$rss" ] && echo -e "$(python3 -c "print(round($(date +%s.%N) - $start, 1))")\t$rss" >> "$out/rss.tsv"
  sleep 5
done
wait "$pid" || { echo "soak: adamesh failed:"; tail -n 20 "$out/stderr.txt"; exit 1; }
python3 - "$out" "$minutes" <<'PY'
import json, re, sys, statistics
out, minutes = sys.argv[1], int(sys.argv[2])
report = json.load(open(f"{out}/report.json"))
rss = [tuple(map(float, l.split())) for l in open(f"{out}/rss.tsv") if l.strip()]
frames = []
with open(f"{out}/live.jsonl") as f:
    next(f)
    for line in f:
        j = json.loads(line)
        frames.append((j["time"], j.get("latency_ms")))
# Cumulative late count once a second from --stats ("late N").
late_series = [int(m.group(1)) for m in re.finditer(r"\| late (\d+) ", open(f"{out}/stderr.txt").read())]
def q(v, p):
    v = sorted(v)
    return v[min(len(v) - 1, int(p * len(v)))] if v else None
rows = []
for m in range(minutes):
    lat = [l for t, l in frames if m * 60 <= t < (m + 1) * 60 and l is not None]
    held = sum(1 for t, l in frames if m * 60 <= t < (m + 1) * 60 and l is None)
    r = [kb for t, kb in rss if m * 60 <= t < (m + 1) * 60]
    late_end = late_series[min(len(late_series) - 1, (m + 1) * 60)] if late_series else None
    rows.append({"minute": m + 1, "rss_mb": round(max(r) / 1024, 1) if r else None,
                 "shown_p50_ms": q(lat, 0.5), "shown_p99_ms": q(lat, 0.99), "frames_shown": len(lat),
                 "held": held, "late_cumulative": late_end})
rss_after_1 = [kb for t, kb in rss if t >= 60]
growth = (max(rss_after_1) - min(rss_after_1)) / 1024 if rss_after_1 else 0.0
p50s = [r["shown_p50_ms"] for r in rows if r["shown_p50_ms"] is not None]
drift = abs(p50s[-1] - p50s[1]) if len(p50s) > 2 else 0.0
# The stats lines come once a second of wall time from the start; the first frame comes first_frame_seconds in.
first = int((report.get("first_frame_seconds") or 0.0) + 1.0)
late_after_first_second = (late_series[-1] - late_series[min(first, len(late_series) - 1)]
                           if late_series else report["late"])
verdicts = {"flat_memory": growth < 10.0, "no_drift": drift < 5.0,
            "no_late_after_first_second": late_after_first_second == 0}
summary = {"minutes": minutes, "rss_growth_after_minute_1_mb": round(growth, 1),
           "shown_p50_drift_ms": round(drift, 2), "late_after_first_second": late_after_first_second,
           "verdicts": verdicts, "report": report, "per_minute": rows}
json.dump(summary, open(f"{out}/soak.json", "w"), indent=1)
with open(f"{out}/soak.md", "w") as md:
    md.write("| minute | peak RSS MB | shown p50 ms | shown p99 ms | shown | held | late (cumulative) |\n")
    md.write("|---|---|---|---|---|---|---|\n")
    for r in rows:
        md.write(f"| {r['minute']} | {r['rss_mb']} | {r['shown_p50_ms']} | {r['shown_p99_ms']} | "
                 f"{r['frames_shown']} | {r['held']} | {r['late_cumulative']} |\n")
print(open(f"{out}/soak.md").read())
print(f"RSS growth after minute 1: {growth:.1f} MB; shown p50 drift {drift:.2f} ms; "
      f"late after the first second: {late_after_first_second}; capture->ready p99 {report['ready_p99_ms']:.1f} ms, "
      f"jitter p99 {report['jitter_p99_ms']:.2f} ms, worker {100 * report['worker_cpu_share']:.1f}% of a core")
print("verdicts:", verdicts)
sys.exit(0 if all(verdicts.values()) else 1)
PY
