#!/usr/bin/env bash
# Load test of `adamesh serve` (release build): for each session count N, N clients stream
# assets/demo/demo.wav in real time at once (scripts/serve_client.py, the `websockets` package), and the
# script records frame latency p50/p99 (the server's measure: arrival of the end of a frame's own audio ->
# the frame's departure), drops, refusals, the server's CPU (share of one core, from /proc) and RSS, and the
# machine's load (uptime) beside each figure. One summary line per N on stdout; JSON in out/serve/load.json,
# a plot in out/serve/load.png.
#
#   bash scripts/serve-load.sh [SESSION_COUNTS...]      (default: 1 2 4 6 8 10 12)
# Environment: LOOKAHEAD_MS (40), REPEAT (2: each session streams the file twice, ~21 s), SKIP_BUILD=1,
# SERVE_ARGS (extra flags for adamesh serve), OUT (out/serve), BIN (target/release/adamesh).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
counts=("$@")
[ ${#counts[@]} -gt 0 ] || counts=(1 2 4 6 8 10 12)
lookahead=${LOOKAHEAD_MS:-40}
repeat=${REPEAT:-2}
out=${OUT:-out/serve}
bin=${BIN:-target/release/adamesh}
py=.venv/bin/python
mkdir -p "$out"
if [ "${SKIP_BUILD:-0}" != 1 ]; then
  nice -n 5 cargo build --release --locked --bin adamesh
fi
max=0
for n in "${counts[@]}"; do [ "$n" -gt "$max" ] && max=$n; done
# Memory per pipeline (model set + streaming state): idle RSS with 1 and with 4 pipelines loaded.
idle_rss_with() {
  local f="$out/rss-probe.out" p a r
  "$bin" serve --listen 127.0.0.1:0 --preload "$1" --capacity 8 >"$f" 2>/dev/null &
  p=$!
  for _ in $(seq 600); do
    a=$(sed -n 's|.*listening on http://||p' "$f" | head -1)
    [ -n "$a" ] && curl -sf "http://$a/readyz" >/dev/null && break
    sleep 0.1
  done
  sleep 1
  r=$(awk '/^VmRSS/ {print $2}' "/proc/$p/status")
  kill $p; wait $p 2>/dev/null || true
  echo "$r"
}
rss1=$(idle_rss_with 1)
rss4=$(idle_rss_with 4)
per_pipeline_mb=$(( (rss4 - rss1) / 3 / 1024 ))
echo "memory: idle RSS $((rss1 / 1024)) MB with 1 pipeline, $((rss4 / 1024)) MB with 4: ${per_pipeline_mb} MB per pipeline"
log="$out/server.log"
# Capacity = the largest count, so that nothing is refused by design; preload them all (RSS is then flat).
# shellcheck disable=SC2086
"$bin" serve --listen 127.0.0.1:0 --capacity "$max" --preload "$max" \
  --lookahead-ms "$lookahead" ${SERVE_ARGS:-} >"$out/server.out" 2>"$log" &
pid=$!
trap 'kill $pid 2>/dev/null || true' EXIT
addr=
for _ in $(seq 600); do
  addr=$(sed -n 's|.*listening on http://||p' "$out/server.out" | head -1)
  [ -n "$addr" ] && break
  sleep 0.1
done
[ -n "$addr" ] || { echo "the server printed no address"; cat "$log"; exit 1; }
until curl -sf "http://$addr/readyz" >/dev/null; do
  kill -0 $pid 2>/dev/null || { echo "the server died"; cat "$log"; exit 1; }
  sleep 0.2
done
rss_kb() { awk '/^VmRSS/ {print $2}' "/proc/$pid/status"; }
cpu_ticks() { awk '{print $14 + $15}' "/proc/$pid/stat"; }
hz=$(getconf CLK_TCK)
idle_rss=$(rss_kb)
results=()
for n in "${counts[@]}"; do
  load_before=$(uptime | sed 's/.*load average: //')
  inf0=$(curl -sf "http://$addr/metrics" | awk '/^adamesh_serve_inference_seconds_total/ {print $2}')
  t0=$(date +%s.%N); c0=$(cpu_ticks)
  peak=0
  ( while kill -0 $pid 2>/dev/null; do r=$(rss_kb); echo "$r"; sleep 0.5; done ) >"$out/rss-$n.txt" &
  sampler=$!
  $py scripts/serve_client.py --url "ws://$addr/v1/stream" --wav assets/demo/demo.wav --sessions "$n" \
    --realtime --repeat "$repeat" --lookahead-ms "$lookahead" --stagger-ms 7 >"$out/client-$n.json"
  c1=$(cpu_ticks); t1=$(date +%s.%N)
  inf1=$(curl -sf "http://$addr/metrics" | awk '/^adamesh_serve_inference_seconds_total/ {print $2}')
  kill $sampler 2>/dev/null || true; wait $sampler 2>/dev/null || true
  peak=$(sort -n "$out/rss-$n.txt" | tail -1)
  load_after=$(uptime | sed 's/.*load average: //')
  line=$($py - "$out/client-$n.json" "$n" "$c0" "$c1" "$t0" "$t1" "$hz" "$peak" "$idle_rss" \
      "$load_before" "$load_after" "$lookahead" "$inf0" "$inf1" <<'PY'
import json, sys
f, n, c0, c1, t0, t1, hz, peak, idle, lb, la, look, inf0, inf1 = sys.argv[1:]
s = json.load(open(f))["summary"]
cpu = (int(c1) - int(c0)) / int(hz) / (float(t1) - float(t0))
row = {"sessions": int(n), "lookahead_ms": int(look), "latency_p50_ms": s["latency_p50_ms"],
       "latency_p99_ms": s["latency_p99_ms"], "latency_max_ms": s["latency_max_ms"], "frames": s["frames"],
       "frames_dropped": s["frames_dropped"], "refused": s["refused"], "completed": s["completed"],
       "errors": s["errors"][:3], "server_cpu_cores": cpu, "server_rss_mb": int(peak) / 1024,
       "server_rss_idle_mb": int(idle) / 1024, "client_cpu_cores": s["client_cpu_s"] / s["wall_s"],
       "wall_s": s["wall_s"], "load_before": lb, "load_after": la,
       # Time in pipeline steps per session per second of wall time: one stream's inference cost in cores
       # (includes waiting for a core when the machine is busy).
       "inference_cores_per_session": (float(inf1) - float(inf0)) / int(n) / (float(t1) - float(t0))}
print(json.dumps(row))
PY
)
  results+=("$line")
  $py -c 'import json,sys; r=json.loads(sys.argv[1]); print("sessions=%(sessions)d p50=%(latency_p50_ms).1fms p99=%(latency_p99_ms).1fms drops=%(frames_dropped)d refused=%(refused)d completed=%(completed)d cpu=%(server_cpu_cores).2f cores (client %(client_cpu_cores).2f, inference/session %(inference_cores_per_session).3f) rss=%(server_rss_mb).0fMB load(before)=%(load_before)s load(after)=%(load_after)s" % r)' "$line"
done
printf '%s\n' "${results[@]}" | $py -c '
import json, sys
rows = [json.loads(l) for l in sys.stdin if l.strip()]
json.dump({"machine": {"nproc": __import__("os").cpu_count()}, "rss_idle_1_pipeline_kb": int(sys.argv[2]),
           "rss_idle_4_pipelines_kb": int(sys.argv[3]), "rss_per_pipeline_mb": int(sys.argv[4]), "rows": rows},
          open(sys.argv[1], "w"), indent=1)
' "$out/load.json" "$rss1" "$rss4" "$per_pipeline_mb"
$py - "$out/load.json" "$out/load.png" <<'PY'
import json, sys
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
d = json.load(open(sys.argv[1]))
rows = d["rows"]
n = [r["sessions"] for r in rows]
fig, ax = plt.subplots(1, 2, figsize=(10, 4))
ax[0].plot(n, [r["latency_p50_ms"] for r in rows], "o-", label="p50")
ax[0].plot(n, [r["latency_p99_ms"] for r in rows], "s-", label="p99")
ax[0].axhline(150, color="grey", ls="--", lw=1, label="target p99 150 ms")
for r in rows:  # the machine's 1-minute load beside each figure
    ax[0].annotate("load " + r["load_before"].split(",")[0], (r["sessions"], r["latency_p99_ms"]),
                   textcoords="offset points", xytext=(0, 6), ha="center", fontsize=7)
ax[0].set_xlabel("concurrent sessions (real-time speech each)")
ax[0].set_ylabel("frame latency, ms")
ax[0].set_title(f"adamesh serve, lookahead {rows[0]['lookahead_ms']} ms")
ax[0].legend()
ax[1].plot(n, [r["server_cpu_cores"] for r in rows], "o-", label="server CPU (cores)")
ax2 = ax[1].twinx()
ax2.plot(n, [r["server_rss_mb"] for r in rows], "s-", color="C2", label="RSS (MB)")
ax[1].set_xlabel("concurrent sessions")
ax[1].set_ylabel("CPU, cores")
ax2.set_ylabel("RSS, MB")
ax[1].set_title("server CPU and RSS")
ax[1].legend(loc="upper left")
ax2.legend(loc="lower right")
fig.tight_layout()
fig.savefig(sys.argv[2], dpi=100)
PY
echo "wrote $out/load.json $out/load.png"
