#!/usr/bin/env bash
# Side-by-side video of one sentence: the head pose of an older bundle's Pose GPT + style database (left) and the
# current one (right), both rendered by `adamesh render --video` with the same expression profile and the style
# each database's rule retrieves from the default profile's reference (models/profiles/default.ref.*).
#   bash scripts/pose-side-by-side.sh [OLD_REV] [SENTENCE_WAV] [OUT_MP4]
# OLD_REV: a git revision whose models/pose_gpt_step.onnx and models/pose_styles.amdb are the old pose files
# (default 441303f^ = bundle 2.0.0). Needs the corpus (data/corpus) for the default sentence and ffmpeg.
set -euo pipefail
cd "$(dirname "$0")/.."
OLD_REV="${1:-441303f^}"
WAV="${2:-data/corpus/wav/adapt_test/adapt_test-ps026-000.wav}"
OUT="${3:-docs/media/pose_old_vs_new_ps026.mp4}"
PY=.venv/bin/python
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/old/profiles"
for f in models/*.onnx models/*.npy models/*.amdb; do ln -s "$PWD/$f" "$work/old/"; done
rm "$work/old/pose_gpt_step.onnx" "$work/old/pose_styles.amdb"
git show "$OLD_REV:models/pose_gpt_step.onnx" > "$work/old/pose_gpt_step.onnx"
git show "$OLD_REV:models/pose_styles.amdb" > "$work/old/pose_styles.amdb"
source scripts/bundle-files.sh
$PY -m adamesh_train.manifest --dir "$work/old" "${BUNDLE_FILES[@]}" > /dev/null
cargo build --release --quiet
BIN=./target/release/adamesh
$BIN --models "$work/old" --profile none profile create --audio models/profiles/default.ref.wav \
    --track models/profiles/default.ref.jsonl --expression models/profiles/example.profile --name old \
    -o "$work/old/profiles/old.profile"
$BIN --models "$work/old" --profile "$work/old/profiles/old.profile" render "$WAV" -o "$work/old.jsonl" \
    --video "$work/old.mp4" --quiet
$BIN render "$WAV" -o "$work/new.jsonl" --video "$work/new.mp4" --quiet
label() {  # "pose VERSION (db VERSION, T .. top_k ..)" from the files' metadata
  $PY - "$1" <<'PYEOF'
import sys
from pathlib import Path
from adamesh_train.common import ort_session
from adamesh_train.pose.style import read_db
d = Path(sys.argv[1])
m = ort_session(d / "pose_gpt_step.onnx").get_modelmeta().custom_metadata_map
print(f"Pose GPT {m['version']}, db {read_db(d / 'pose_styles.amdb')[1].get('version')}, "
      f"T {float(m['temperature']):g} top_k {m['top_k']}")
PYEOF
}
lo=$(label "$work/old"); ln=$(label models)
mkdir -p "$(dirname "$OUT")"
tmp="$OUT.tmp.$$.mp4"
ffmpeg -y -v error -i "$work/old.mp4" -i "$work/new.mp4" -filter_complex \
  "[0:v]drawtext=text='$lo':x=10:y=10:fontsize=16:fontcolor=white:box=1:boxcolor=black@0.5[a];\
[1:v]drawtext=text='$ln':x=10:y=10:fontsize=16:fontcolor=white:box=1:boxcolor=black@0.5[b];[a][b]hstack=inputs=2[v]" \
  -map "[v]" -map 0:a -c:v libx264 -pix_fmt yuv420p -crf 28 -c:a aac -shortest "$tmp"
mv "$tmp" "$OUT"
echo "wrote $OUT (left: $lo; right: $ln)"
