"""Checks a LiveLink Face CSV that `adamesh render` wrote, read with Python's csv module (not this project's
reader). Run by tests/livelink_csv.rs: `python livelink_csv_check.py FILE.csv FPS FRAMES`.

Checks: the LiveLink Face recording header (Timecode, BlendShapeCount, the 52 ARKit names in UpperCamelCase,
the head and eye angles); every row has as many fields, BlendShapeCount 61 and numbers; the Timecode of row n
is frame n at FPS (HH:MM:SS:FF.mmm, FF.mmm the frame within the second), so no two rows share one.
"""

import csv
import json
import re
import sys

TAIL = ["HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll", "RightEyeYaw",
        "RightEyePitch", "RightEyeRoll"]
TIMECODE = re.compile(r"^(\d{2,}):(\d{2}):(\d{2}):(\d{2,})\.(\d{3})$")


def fail(msg):
    print(f"livelink_csv_check: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    path, fps, frames = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    if header[:2] != ["Timecode", "BlendShapeCount"] or header[-9:] != TAIL or len(header) != 2 + 61:
        fail(f"header {header}")
    names = header[2:54]
    if len(set(names)) != 52 or not all(re.match(r"^[A-Z][A-Za-z]+$", n) for n in names):
        fail(f"blendshape columns {names}")
    if len(body) != frames:
        fail(f"{len(body)} rows, want {frames}")
    seen = set()
    for n, r in enumerate(body):
        if len(r) != len(header):
            fail(f"row {n} has {len(r)} fields")
        if r[1] != "61":
            fail(f"row {n}: BlendShapeCount {r[1]}")
        values = [float(v) for v in r[2:]]
        if not all(0.0 <= v <= 1.0 for v in values[:52]):
            fail(f"row {n}: a weight outside [0, 1]")
        m = TIMECODE.match(r[0])
        if not m:
            fail(f"row {n}: timecode {r[0]!r}")
        h, mi, s, ff, ms = (int(g) for g in m.groups())
        # frame n at fps, in thousandths of a frame: n * 1000 = (second * fps + ff.mmm) * 1000
        at = ((h * 3600 + mi * 60 + s) * round(fps * 1000)) + ff * 1000 + ms
        if at != n * 1000:
            fail(f"row {n}: timecode {r[0]} is not frame {n} at {fps} fps")
        if r[0] in seen:
            fail(f"row {n}: timecode {r[0]} repeats")
        seen.add(r[0])
    print(json.dumps({"rows": len(body)}))


if __name__ == "__main__":
    main()
