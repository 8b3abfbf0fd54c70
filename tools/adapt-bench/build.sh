#!/usr/bin/env bash
# Cold release build of each Rust candidate in its own target folder (target/<candidate>), timed, one job
# (-j 1: the machine is shared). Appends "<candidate> rc=.. seconds=.. cpu_seconds=.. load=.." (wall clock, user +
# system CPU time of the whole build, load average at the end) to target/build-times.txt.
# A cold measurement needs an empty target/<candidate>: remove it first (rm -rf target/candle).
set -uo pipefail
here=$(cd "$(dirname "$0")" && pwd)
cd "$here"
mkdir -p target
for c in ${CANDIDATES:-candle burn ort-training}; do
  s=$(date +%s.%N)
  CARGO_TARGET_DIR=target/$c /usr/bin/time -f "%U %S" -o target/cpu-$c.txt nice -n 10 cargo build --locked --release -j "${JOBS:-1}" --features "$c" --bins \
    > "target/build-$c.log" 2>&1
  rc=$?
  e=$(date +%s.%N)
  echo "$c rc=$rc seconds=$(echo "$e - $s" | bc) cpu_seconds=$(awk '{print $1 + $2}' target/cpu-$c.txt) load=$(cut -d' ' -f1-3 /proc/loadavg | tr ' ' ,) jobs=${JOBS:-1}" >> target/build-times.txt
done
