#!/usr/bin/env bash
# Creates the toolkit's virtual environment in .venv and installs training/ (editable) with its requirements.
# Idempotent: reinstalls only when training/requirements*.txt or pyproject.toml changed.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv="$root/.venv"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
stamp="$venv/.adamesh-stamp"
want=$(cat "$root"/training/pyproject.toml "$root"/training/requirements*.txt 2>/dev/null | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "setup-python: .venv up to date"
  exit 0
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip
for req in "$root"/training/requirements*.txt; do
  [ -f "$req" ] && "$venv/bin/python" -m pip install -q --disable-pip-version-check -r "$req"
done
"$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps -e "$root/training"
echo "$want" > "$stamp"
echo "setup-python: .venv ready"
