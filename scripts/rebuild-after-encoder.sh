#!/usr/bin/env bash
# Rebuilds everything trained on the speech encoder's features after models/speech_encoder.onnx changed (a new
# `python -m adamesh_train.encoder export`): the feature cache, the expression adapter (fine-tuned from the shipped
# weights), Pose GPT (the shipped VQ-VAE is kept: its checkpoint is recovered from its ONNX files when missing),
# the pose style database, the bundled profiles, the manifest and the golden vectors.
#   bash scripts/rebuild-after-encoder.sh VERSION [MINUTES]
# MINUTES (default 25) is the wall-clock budget of each of the two trainings, which run side by side, one thread
# each. Every training step resumes from its last checkpoint when the script is run again.
set -euo pipefail
cd "$(dirname "$0")/.."
V="${1:?usage: rebuild-after-encoder.sh VERSION [MINUTES]}"
MIN="${2:-25}"
PY=.venv/bin/python
CK=data/checkpoints
export OMP_NUM_THREADS=1
step() { echo "== $(date -u +%H:%M:%S) $*"; }

step "1/5 feature cache (clean + 2 augmented copies), 2 processes"
$PY -m adamesh_train.expression cache-features --encoder models/speech_encoder.onnx --aug-copies 2 --shard 0/2 &
p0=$!
$PY -m adamesh_train.expression cache-features --encoder models/speech_encoder.onnx --aug-copies 2 --shard 1/2 &
p1=$!
wait $p0
wait $p1

step "2/5 expression adapter and Pose GPT, side by side ($MIN min each)"
[ -f $CK/pose_vq/best.pt ] || $PY -m adamesh_train.pose vq-from-onnx --out $CK/pose_vq/best.pt
$PY -m adamesh_train.expression pretrain --corpus data/corpus --encoder models/speech_encoder.onnx \
    --init models/expression.weights.amdb --out $CK/expression-$V --steps 6000 --batch 16 --lr 1e-3 \
    --time-limit $((MIN * 60)) --time-schedule --val-limit 40 --lip-weight 3 --bilabial-weight 40 \
    --aug-copies 2 --real-train > $CK/expression-$V.log 2>&1 &
pe=$!
$PY -m adamesh_train.pose train-gpt --variant full --d 128 --heads 4 --dropout 0.2 --style-input descriptor --style-noise 0.3 \
    --steps 1500 --time-limit $((MIN * 60)) \
    --vq $CK/pose_vq/best.pt --out $CK/pose_gpt-$V > $CK/pose_gpt-$V.log 2>&1 &
pg=$!
wait $pe
wait $pg
tail -n 3 $CK/expression-$V.log $CK/pose_gpt-$V.log

step "3/5 exports"
$PY -m adamesh_train.expression export --model $CK/expression-$V/last.pt --out models/expression.onnx --version "$V" \
    --time --description "AdaMesh expression adapter $V (streaming; lip-gap loss on p/b/m; fine-tuned from the previous \
release's weights on this speech encoder's features, with augmented-audio copies and recorded prompts; no profile merged)"
$PY -m adamesh_train.expression export-weights --model $CK/expression-$V/last.pt
$PY -m adamesh_train.pose export --gpt-only --gpt $CK/pose_gpt-$V/best.pt --version "$V" --out models

step "4/5 style database, example profile"
$PY -m adamesh_train.pose build-db --vq $CK/pose_vq/best.pt --gpt $CK/pose_gpt-$V/best.pt --version "$V" \
    --out models/pose_styles.amdb
$PY -m adamesh_train.expression adapt --audio models/profiles/example.ref.wav \
    --track models/profiles/example.ref.csv --name example --out models/profiles/example.profile

step "5/5 bundle: manifest, default profile, golden vectors"
bash scripts/make-bundle.sh
$PY -m adamesh_train.pose golden --out tests/fixtures/golden
step "done"
