#!/usr/bin/env bash
# Mutation-fuzzes every reader of untrusted files (tests/fuzz_readers.rs) for about MINUTES minutes in all,
# split evenly over the targets, with a fresh seed. Crashes are saved under tests/fuzz/crashes/<target>/ and
# replayed by every `cargo test` from then on (commit them with the fix). An aborted run (a refused huge
# allocation) leaves its input in target/fuzz-current/<target>.
#   bash scripts/fuzz.sh MINUTES [TARGET]     targets: wav container manifest config track_csv track_jsonl avatar
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
minutes=${1:?usage: scripts/fuzz.sh MINUTES [TARGET]}
target=${2:-}
case "$minutes" in
  ''|*[!0-9.]*) echo "fuzz: MINUTES must be a positive number" >&2; exit 2 ;;
esac
targets=7
[ -n "$target" ] && targets=1
seconds=$(python3 -c "print(max(1.0, $minutes * 60 / $targets))")
seed=${ADAMESH_FUZZ_SEED:-$(date +%s)}
echo "fuzz: ${seconds} s per target, seed $seed"
ADAMESH_FUZZ_SECONDS=$seconds ADAMESH_FUZZ_SEED=$seed ADAMESH_FUZZ_TARGET=$target \
  cargo test --release --locked --test fuzz_readers -- --nocapture
