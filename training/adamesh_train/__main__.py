"""python -m adamesh_train <command> [options]: the toolkit's single-module tools.

    golden     --models models --out tests/fixtures/golden    golden vectors of encoder + expression (golden.py)
    manifest   --dir models FILE... ROLE=FILE...               models/manifest.toml (manifest.py)
    fixtures   --out tests/fixtures/models --seed 0            random-weight runtime fixtures (fixtures.py)
    avatar     --out ../assets/avatar/head.amav                the avatar head asset (avatar.py)
    reference  --corpus data/corpus --persona ps026 --out models/profiles/default.ref   reference pair (reference.py)

`python -m adamesh_train.<command> [options]` runs the same (each module forwards here). The model tools have their
own: python -m adamesh_train.{corpus,encoder,expression,pose} --help.
"""
from __future__ import annotations

import argparse
import ast
import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = ("golden", "manifest", "fixtures", "avatar", "reference")


def _doc(command: str) -> str:
    """The command module's docstring (its help text), read without importing it (torch / onnx load slowly)."""
    origin = importlib.util.find_spec(f"{__package__ or 'adamesh_train'}.{command}").origin
    return ast.get_docstring(ast.parse(Path(origin).read_text(encoding="utf-8"))) or ""


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m adamesh_train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)

    def add(name):
        return sub.add_parser(name, description=_doc(name), formatter_class=argparse.RawDescriptionHelpFormatter)

    p = add("golden")
    p.add_argument("--models", type=Path, default=ROOT / "models")
    p.add_argument("--out", type=Path, default=ROOT / "tests/fixtures/golden")
    p = add("manifest")
    p.add_argument("--dir", type=Path, default=Path("models"))
    p.add_argument("files", nargs="+", help="ONNX file names inside --dir, or ROLE=FILE for data files; one per role")
    p = add("fixtures")
    p.add_argument("--out", type=Path, default=Path("tests/fixtures/models"))
    p.add_argument("--seed", type=int, default=0)
    p = add("avatar")
    p.add_argument("--out", required=True, help="output .amav path")
    p.add_argument("--anny-dir", default=None, help="anny package directory (or the unpacked wheel)")
    p = add("reference")
    p.add_argument("--corpus", type=Path, default=Path("data/corpus"))
    p.add_argument("--persona", required=True)
    p.add_argument("--split", default="adapt")
    p.add_argument("--seconds", type=float, default=12.0)
    p.add_argument("--out", type=Path, required=True)
    return ap


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    # Each command's module is imported when chosen: most load torch / onnx, which the others do not need.
    if a.cmd == "golden":
        from .golden import make
        print(make(a.models, a.out))
    elif a.cmd == "manifest":
        from .manifest import write
        print(write(a.dir, a.files))
    elif a.cmd == "fixtures":
        from .fixtures import make_fixtures
        enc, expr = make_fixtures(a.out, a.seed)
        print(f"wrote {enc} ({enc.stat().st_size} B), {expr} ({expr.stat().st_size} B), manifest")
    elif a.cmd == "avatar":
        from .avatar import build_avatar
        print(build_avatar(a.out, a.anny_dir))
    elif a.cmd == "reference":
        from .reference import make
        print(make(a.corpus, a.persona, a.out, a.split, a.seconds))
    return 0


def run(command: str, argv=None) -> None:
    """`python -m adamesh_train.<command> ARGS` (the form models/*.md and tests/*.rs name) = `... adamesh_train
    <command> ARGS`; exits with main's status."""
    sys.exit(main([command, *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    sys.exit(main())
