#!/usr/bin/env bash
# Rebuilds models/manifest.toml and the bundled default profile from the files in models/ (run after any model
# in models/ changes). The reference pair is cut from the corpus (data/corpus, `python -m adamesh_train.corpus`).
#   bash scripts/make-bundle.sh [PERSONA]
set -euo pipefail
cd "$(dirname "$0")/.."
PERSONA="${1:-ps026}"
PY=.venv/bin/python
source scripts/bundle-files.sh
$PY -m adamesh_train.encoder split --model models/speech_encoder.onnx
$PY -m adamesh_train.encoder stream-export --model models/speech_encoder.onnx
$PY -m adamesh_train.expression export-step
$PY -m adamesh_train.manifest --dir models "${BUNDLE_FILES[@]}" > /dev/null
$PY -m adamesh_train.reference --corpus data/corpus --persona "$PERSONA" --out models/profiles/default.ref
cargo build --release --quiet
./target/release/adamesh --models models --profile none profile create \
    --audio models/profiles/default.ref.wav --track models/profiles/default.ref.jsonl \
    --expression models/profiles/example.profile --name "$PERSONA" -o models/profiles/default.profile
$PY -m adamesh_train.manifest --dir models "${BUNDLE_FILES[@]}" profile=profiles/default.profile
$PY -m adamesh_train.golden --models models --out tests/fixtures/golden
