#!/usr/bin/env bash
# Sets up everything (idempotent) and runs every test: Rust (fmt, clippy, unit + integration, including the
# virtual-microphone capture test) and the Python toolkit's pytest suite.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
bash scripts/setup.sh
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy"
cargo clippy --locked --all-targets -- -D warnings
echo "== cargo test"
cargo test --locked --all-targets
echo "== disk used by target/: $(du -sh target 2>/dev/null | cut -f1)"
echo "== pytest training/tests"
.venv/bin/python -m pytest -q training/tests
