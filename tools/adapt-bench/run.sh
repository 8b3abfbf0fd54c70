#!/usr/bin/env bash
# Runs the measurements of the README table and writes results.json:
#   gradient checks, ms per step at 1 and 2 threads (median of STEPS after 5 warm-up steps) for each Rust
#   candidate built by build.sh, the PyTorch baseline (the toolkit's modules), the ORT training probes, and
#   per candidate: dependency count (cargo tree, normal edges, unique crates), binary size, build time
#   (target/build-times.txt from build.sh).
# PARTS (default "candle burn torch ort") picks what to (re)measure; each part's raw lines go to
# target/raw-<part>.jsonl and results.json is assembled from all of them, so parts can be rerun alone.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
steps=${STEPS:-30}
mkdir -p "$here/target"
for part in ${PARTS:-candle burn torch ort}; do
  raw=$here/target/raw-$part.jsonl
  case $part in
    candle|burn)
      bin=$here/target/$part/release/bench-$part
      [ -x "$bin" ] || { echo "run.sh: $bin missing (build.sh first)"; continue; }
      : > "$raw"
      "$bin" --gradcheck | tee -a "$raw"
      for t in 1 2; do RAYON_NUM_THREADS=$t MATMUL_NUM_THREADS=$t "$bin" --steps "$steps" | tee -a "$raw"; done ;;
    torch)
      PYTHONPATH=$root/training "$root/.venv/bin/python" "$here/torch_bench.py" "$steps" | tee "$raw" ;;
    ort)
      # the project's libonnxruntime (scripts/setup-ort.sh) and the last onnxruntime-training wheel's library
      : > "$raw"
      libs=$(ls "$root"/.deps/onnxruntime/onnxruntime/capi/libonnxruntime.so.* | head -n1)
      wheel=$here/target/ort-training-wheel
      if [ ! -d "$wheel/onnxruntime" ]; then
        "$root/.venv/bin/pip" download -q --no-deps onnxruntime-training-cpu==1.19.2 -d "$wheel"
        python3 -m zipfile -e "$wheel"/onnxruntime_training_cpu-*.whl "$wheel"
      fi
      libs="$libs $(ls "$wheel"/onnxruntime/capi/onnxruntime_pybind11_state*.so)"
      probe=$here/target/ort-training/release/probe-ort-training
      for lib in $libs; do
        if [ -x "$probe" ]; then "$probe" "$lib" | tee -a "$raw"; fi
      done
      python3 "$here/ort_probe.py" $libs | sed 's/^{/{"kind":"c-api-probe",/' | tee -a "$raw" ;;
  esac
done
python3 - "$here" <<'PY'
import glob, json, os, subprocess, sys
here = sys.argv[1]
rows = []
for f in sorted(glob.glob(os.path.join(here, "target", "raw-*.jsonl"))):
    rows += [json.loads(l) for l in open(f) if l.strip().startswith("{")]
times = {}
bt = os.path.join(here, "target", "build-times.txt")
if os.path.exists(bt):
    for line in open(bt):
        f = line.split()
        kv = dict(x.split("=", 1) for x in f[1:] if "=" in x)
        if kv.get("rc") == "0":
            times[f[0]] = {"seconds": round(float(kv["seconds"]), 1),
                           "cpu_seconds": float(kv["cpu_seconds"]) if "cpu_seconds" in kv else None,
                           "load_at_end": kv.get("load"), "jobs": kv.get("jobs")}
meta = {}
for c, binname in (("candle", "bench-candle"), ("burn", "bench-burn"), ("ort-training", "probe-ort-training")):
    tree = subprocess.run(["cargo", "tree", "--locked", "--manifest-path", os.path.join(here, "Cargo.toml"),
                           "--features", c, "-e", "normal", "--prefix", "none"], capture_output=True, text=True)
    crates = {l.split(" (")[0].strip() for l in tree.stdout.splitlines() if l.strip()}
    crates = {x for x in crates if x and not x.startswith("adapt-bench ")}
    b = os.path.join(here, "target", c, "release", binname)
    meta[c] = {"dependencies": len(crates), "binary_bytes": os.path.getsize(b) if os.path.exists(b) else None,
               "cold_release_build": times.get(c)}
out = {"machine": {"cpus": os.cpu_count(), "loadavg_at_end": open("/proc/loadavg").read().split()[:3]},
       "steps": int(os.environ.get("STEPS", "30")), "build": meta, "results": rows}
json.dump(out, open(os.path.join(here, "results.json"), "w"), indent=1)
print("wrote", os.path.join(here, "results.json"))
PY
