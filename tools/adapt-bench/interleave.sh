#!/usr/bin/env bash
# Load-robust comparison on a shared machine: ROUNDS rounds, each timing candle, burn and PyTorch ("matched")
# back to back at THREADS threads (20 steps each), so that every candidate sees the same load. Raw lines (with
# "round") go to target/raw-interleaved-t<threads>.jsonl; run.sh folds them into results.json.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
threads=${THREADS:-1 2}
raw=$here/target/raw-interleaved-t${threads// /_}.jsonl
: > "$raw"
for r in $(seq 1 "${ROUNDS:-3}"); do
  for t in $threads; do
    for c in candle burn; do
      RAYON_NUM_THREADS=$t MATMUL_NUM_THREADS=$t "$here/target/$c/release/bench-$c" --steps 20 | sed "s/^{/{\"round\":$r,\"set\":\"interleaved\",/" | tee -a "$raw"
    done
    PYTHONPATH=$root/training "$root/.venv/bin/python" -c "
import json, sys; sys.path.insert(0, '$here'); import torch_bench as b
print(json.dumps({'round': $r, 'set': 'interleaved', **b.run('matched', $t, 20)}))" | tee -a "$raw"
  done
done
