"""Prints the README's table (markdown) from results.json."""
import json
import os

here = os.path.dirname(os.path.abspath(__file__))
r = json.load(open(os.path.join(here, "results.json")))
timing = {(x["candidate"], x["threads"]): x for x in r["results"] if x.get("kind") == "timing" and "round" not in x}
rounds = {}
for x in r["results"]:
    if x.get("kind") == "timing" and "round" in x:
        rounds.setdefault((x["candidate"], x["threads"]), []).append(x["median_ms"])


def inter(c, t=1):
    v = sorted(rounds.get((c, t), []))
    return f"{v[len(v) // 2]:.0f} ({'/'.join(f'{m:.0f}' for m in v)})" if v else "-"

grad = {x["candidate"]: x for x in r["results"] if x.get("kind") == "gradcheck"}


def ms(c, t):
    x = timing.get((c, t))
    return f"{x['median_ms']:.0f} (p10 {x['p10_ms']:.0f})" if x else "not measured"


def build(c):
    b = r["build"].get(c) or {}
    t = b.get("cold_release_build")
    size = f"{b['binary_bytes'] / 2**20:.1f} MiB" if b.get("binary_bytes") else "-"
    if t:
        cpu = f", {t['cpu_seconds']:.0f} s CPU" if t.get("cpu_seconds") else ""
        bt = f"{t['seconds'] / 60:.1f} min wall{cpu} (-j {t['jobs'] or 1}, load {t['load_at_end']})"
    else:
        bt = "not finished"
    return bt, str(b.get("dependencies", "-")), size


def gc(c):
    g = grad.get(c)
    if not g:
        return "-"
    return f"{'pass' if g['pass'] else 'FAIL'}: {g['checked']} entries, max abs err {g['max_abs_err']}, max rel {g['max_rel_err']}"


print("| candidate | 1 thread, interleaved: median (rounds) | 2 threads, interleaved: median (rounds) | 1 thread, run.sh | 2 threads, run.sh | cold release build | deps (crates) | binary | gradient check (f64, FD) |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for c, key in (("candle", "candle"), ("burn-ndarray", "burn")):
    bt, deps, size = build(key)
    print(f"| {c} | {inter(c)} | {inter(c, 2)} | {ms(c, 1)} | {ms(c, 2)} | {bt} | {deps} | {size} | {gc(c)} |")
print(f"| ort `training` | - | - | cannot run: no training-enabled libonnxruntime >= 1.31 obtainable (below) | | | "
      f"{r['build'].get('ort-training', {}).get('dependencies', '-')} | - | - |")
for c, label in (("pytorch-matched", "PyTorch, same workload"), ("pytorch-toolkit", "PyTorch, adapt() loop body")):
    v = timing.get((c, 1), {}).get("torch", "")
    print(f"| {label} (torch {v}) | {inter(c)} | {inter(c, 2)} | {ms(c, 1)} | {ms(c, 2)} | - | - | - | - |")
