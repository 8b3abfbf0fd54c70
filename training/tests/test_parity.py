"""expression.parity: the joined reference both implementations adapt on stays aligned with its track, and the
toolkit's own track reader takes it as written."""
from __future__ import annotations

import io
import json
import sys
from contextlib import redirect_stdout

import numpy as np

from adamesh_train.corpus.audio import read_wav
from adamesh_train.corpus.generate import run_plan
from adamesh_train.corpus.plan import make_plan
from adamesh_train.expression import data as D
from adamesh_train.expression.parity import HOP, markdown, reference_files


def test_reference_joins_the_adapt_split_aligned(tmp_path):
    corpus = tmp_path / "corpus"
    with redirect_stdout(io.StringIO()):
        run_plan(make_plan("tiny", 0), corpus, jobs=1, log=sys.stdout)
    rows = [r for r in D.corpus_rows(corpus, ("adapt",))]
    persona = rows[0]["persona"]
    mine = [r for r in rows if r["persona"] == persona]
    ref = reference_files(corpus, persona, tmp_path / "ref")
    want = np.concatenate([np.load(corpus / r["npz"])["expression"] for r in mine])
    track = D.read_track(ref["track"])
    np.testing.assert_allclose(track, want, atol=1e-6)
    x, sr = read_wav(ref["wav"])
    assert sr == 16000 and len(x) == len(want) * HOP
    # Each utterance's audio starts where its frames start.
    first = mine[0]
    a, _ = read_wav(corpus / first["wav"])
    n = min(len(a), len(np.load(corpus / first["npz"])["expression"]) * HOP)
    np.testing.assert_allclose(x[:n], a[:n], atol=1.0 / 32767 + 1e-6)
    assert ref["utterances"] == len(mine) and abs(ref["seconds"] - len(want) / 25) < 1e-9
    head = json.loads(ref["track"].read_text().splitlines()[1])["head"]
    assert set(head) == {"pitch", "yaw", "roll"}


def test_markdown_table_reports_the_difference():
    run = {"toolkit": {"l1": 0.02, "lve_mm": 2.0}, "rust": {"l1": 0.021, "lve_mm": 1.9}}
    res = {"personas": {"ps001": {"reference_s": 10.0, "test_utterances": 8,
                                  "pretrained": {"l1": 0.03, "lve_mm": 3.0}, "runs": {"0": run},
                                  "toolkit_mean": run["toolkit"], "rust_mean": run["rust"],
                                  "rust_vs_toolkit_pct": {"l1": 5.0, "lve_mm": -5.0}}}}
    md = markdown(res)
    assert "| ps001 | 10.0 | 8 |" in md and "+5.0 % / -5.0 %" in md
