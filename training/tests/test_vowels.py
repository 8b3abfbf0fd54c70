"""The real-speech articulation measure (expression/vowels.py) on hand-made predictions and alignments."""
import numpy as np

from adamesh_train.arkit import INDEX
from adamesh_train.expression.vowels import FRAME_SAMPLES, OPENNESS, articulation, heldout_groups

JAW, CLOSE = INDEX["jawOpen"], INDEX["mouthClose"]


def _utterance(gap_of):
    """One prompt: every vowel of OPENNESS for 20 frames with lip gap gap_of(vowel), then a 2-frame B closed."""
    segs, frames, t = [], [], 0
    for v in OPENNESS:
        segs.append((v, t * FRAME_SAMPLES, (t + 20) * FRAME_SAMPLES))
        frames += [gap_of(v)] * 20
        t += 20
    segs.append(("B", t * FRAME_SAMPLES + 100, (t + 2) * FRAME_SAMPLES - 100))
    frames += [0.0, 0.3]
    y = np.zeros((len(frames), 52), np.float32)
    y[:, JAW] = np.asarray(frames) + 0.02
    y[:, CLOSE] = 0.02
    return y, segs


def test_openness_order_and_closure():
    y, segs = _utterance(lambda v: 0.05 * OPENNESS[v])
    r = articulation([y], [segs])
    assert abs(r["spearman_gap"] - 1.0) < 1e-9 and set(r["vowels"]) == set(OPENNESS)
    assert r["closure_rate"] == 1.0 and r["pbm_segments"] == 1  # closed on one overlapping frame
    assert r["false_closure_vowels"] == 0.0 and r["vowel_frames"] == 20 * len(OPENNESS)
    # reversed order: rank correlation -1; a vowel below the gap threshold counts as a false closure
    y, segs = _utterance(lambda v: 0.3 - 0.05 * OPENNESS[v])
    r = articulation([y], [segs])
    assert abs(r["spearman_gap"] + 1.0) < 1e-9
    y, segs = _utterance(lambda v: 0.01 if v == "IY" else 0.2)
    r = articulation([y], [segs])
    assert abs(r["false_closure_vowels"] - 1 / len(OPENNESS)) < 1e-9


def test_open_bilabial_is_a_miss_and_short_vowels_are_left_out():
    y, segs = _utterance(lambda v: 0.2)
    y[-2:, JAW] = 0.3  # the mouth never closes on the B
    segs = [(p, a, b) if p != "AA" else (p, a, a + FRAME_SAMPLES - 1) for p, a, b in segs]  # AA: no interior frame
    r = articulation([y], [segs])
    assert r["closure_rate"] == 0.0 and "AA" not in r["vowels"]


def test_heldout_groups_use_reliable_transcripts_only():
    rows = [{"id": f"real-allison-x{i}", "split": "real", "transcript_source": s}
            for i, s in enumerate(["filename", "reference", "asr", "reference-unconfirmed"] * 10)]
    g = heldout_groups(rows)
    assert all(r["transcript_source"] in ("filename", "reference") for r in g["heldout"])
    assert all(r["transcript_source"] == "reference" for r in g["reference"])
    assert len(g["heldout"]) + len(g["reference"]) <= 20
