"""Command line: generate a corpus, plot an utterance, list the voices.

    python -m adamesh_train.corpus [generate] --size {tiny,small,full} --seed 0 --out data/corpus --jobs 2
    python -m adamesh_train.corpus plot --corpus data/corpus --utt ID --out utt.png
    python -m adamesh_train.corpus voices
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .generate import run_plan
from .plan import SIZES, UttSpec, make_plan, utt_seed, voice_split
from .plot import plot_utterance
from .tts import check_tools, voice_catalogue


def _parse_voices(arg: str | None) -> tuple[set[str] | None, list[str]]:
    if not arg:
        return None, []
    known = {v.id for v in voice_catalogue()}
    names = [v.strip() for v in arg.split(",") if v.strip()]
    return {n for n in names if n in known}, [n for n in names if n not in known]


def _custom_plan(path: Path, plan):
    """Utterances from a JSONL file of {"text", "voice", optional "id", "persona", "split"}; everything else
    comes from the seed. Lines that are not valid JSON are reported and skipped."""
    specs, bad = [], []
    default_persona = plan.personas[0].id
    for i, line in enumerate(path.read_text().splitlines()):
        if not line.strip():
            continue
        try:
            d = json.loads(line)
            if not isinstance(d, dict):
                raise ValueError("not an object")
        except ValueError as e:
            bad.append(f"line {i + 1}: {e}")
            continue
        uid = str(d.get("id") or f"custom-{i:05d}")
        seed = utt_seed(plan.seed, uid)
        specs.append(UttSpec(id=uid, split=str(d.get("split", "custom")), persona=str(d.get("persona",
                             default_persona)), voice=str(d.get("voice", "")), text=str(d.get("text", "")),
                             source="custom", seed=seed))
    plan.utterances = specs
    return plan, bad


def cmd_generate(a) -> int:
    t0 = time.time()
    only, unknown = _parse_voices(a.voices)
    for u in unknown:
        print(f"corpus: error: unknown voice {u!r} (see `python -m adamesh_train.corpus voices`); skipped",
              file=sys.stderr)
    if only is not None and not only:
        print("corpus: error: none of the requested voices exists", file=sys.stderr)
        return 2
    plan = make_plan(a.size, a.seed, only, real=not a.no_real)
    if a.plan:
        plan, bad = _custom_plan(Path(a.plan), plan)
        for b in bad:
            print(f"corpus: error: {a.plan}: {b}; skipped", file=sys.stderr)
    if a.limit:
        plan.utterances = plan.utterances[: a.limit]
    report = run_plan(plan, Path(a.out), jobs=a.jobs)
    print(f"corpus: wall time {time.time() - t0:.1f} s; report in {Path(a.out) / 'report.json'}")
    return 0 if report["utterances"] > 0 else 1


def cmd_plot(a) -> int:
    plot_utterance(Path(a.corpus), a.utt, Path(a.out))
    print(a.out)
    return 0


def cmd_voices(a) -> int:
    tools = check_tools()
    for v in voice_catalogue():
        print(f"{v.id:28s} {v.backend:9s} speaker={v.speaker:24s} {v.sex} {v.accent:12s} "
              f"split={voice_split(v):5s} {tools.get(v.backend, '?')}")
    return 0


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-") and argv[0] not in ("-h", "--help"):
        argv.insert(0, "generate")
    ap = argparse.ArgumentParser(prog="python -m adamesh_train.corpus", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="make (or resume) a corpus")
    g.add_argument("--size", choices=sorted(SIZES), default="tiny")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--out", default="data/corpus")
    g.add_argument("--jobs", type=int, default=1)
    g.add_argument("--voices", help="comma-separated voice ids to use (default: all)")
    g.add_argument("--plan", help="JSONL of custom utterances {text, voice, id?, persona?, split?}")
    g.add_argument("--no-real", action="store_true", help="leave out the real (Allison) speech")
    g.add_argument("--limit", type=int, default=0, help="make only the first N planned utterances")
    g.set_defaults(func=cmd_generate)
    p = sub.add_parser("plot", help="plot one utterance to PNG")
    p.add_argument("--corpus", default="data/corpus")
    p.add_argument("--utt", required=True)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_plot)
    v = sub.add_parser("voices", help="list the voices and whether their backend is installed")
    v.set_defaults(func=cmd_voices)
    a = ap.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
