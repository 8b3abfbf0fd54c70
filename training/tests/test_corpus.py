"""End-to-end tests of the corpus generator on the tiny setting: every backend runs, phone timings match the
audio, lips close on every p/b/m, files and manifest are consistent, output is byte-identical for a seed, splits
are disjoint, bad input is reported without stopping the run."""
from __future__ import annotations

import io
import json
import subprocess
import sys
from collections import Counter
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from adamesh_train.arkit import FPS, SAMPLE_RATE
from adamesh_train.corpus.audio import frame_count, read_wav
from adamesh_train.corpus.expression import closure_frames, lips_sealed
from adamesh_train.corpus.generate import run_plan
from adamesh_train.corpus.phones import BILABIALS, PHONES, SIL, VOWELS, Segment, TABLES, to_arpabet
from adamesh_train.corpus.plan import SIZES, UttSpec, make_plan, voice_split
from adamesh_train.corpus.tts import get_voice, synthesize, voice_catalogue

BACKENDS = {"mbrola", "flite", "festival", "espeak", "piper"}


def _generate(out: Path, jobs: int, seed: int = 0) -> tuple[dict, str]:
    buf = io.StringIO()
    with redirect_stdout(buf):
        report = run_plan(make_plan("tiny", seed), out, jobs=jobs, log=sys.stdout)
    return report, buf.getvalue()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    report, log = _generate(out, jobs=2)
    rows = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    return out, report, rows, log


def _segments(z) -> list[Segment]:
    return [Segment(PHONES[i], int(s), int(e)) for i, s, e in zip(z["phone_id"], z["phone_start"], z["phone_end"])]


def test_tiny_runs_all_backends_without_failures(tiny):
    out, report, rows, log = tiny
    assert report["failed"] == 0, (out / "failures.jsonl").read_text()
    assert {r["backend"] for r in rows} >= BACKENDS | {"recorded"}
    assert {r["split"] for r in rows} == {"train", "val", "adapt", "adapt_test", "test", "real"}
    assert report["utterances"] == len(rows) == report["planned"]


def test_phone_durations_match_audio(tiny):
    out, _, rows, _ = tiny
    for r in rows:
        x, sr = read_wav(out / r["wav"])
        assert sr == SAMPLE_RATE and len(x) == r["n_samples"]
        z = np.load(out / r["npz"])
        segs = _segments(z)
        # contiguous tiling of the whole audio
        assert segs[0].start == 0 and all(a.end == b.start for a, b in zip(segs, segs[1:]))
        total = sum(s.end - s.start for s in segs)
        assert abs(total - len(x)) / SAMPLE_RATE <= 0.010, r["id"]
        # the synthesizer's own timing ended within 10 ms of its audio
        assert r["residual_ms"] <= 10.0, r["id"]
        # words lie on phone boundaries, in order
        bounds = {s.start for s in segs} | {segs[-1].end}
        for s, e in zip(z["word_start"], z["word_end"]):
            assert s in bounds and e in bounds and s < e
        assert list(z["word_start"]) == sorted(z["word_start"])


def test_timings_agree_with_the_signal(tiny):
    """Independent of the synthesizer's report: vowels are loud, long pauses inside the audio are quiet."""
    out, _, rows, _ = tiny
    by_backend = {}
    for r in rows:
        z = np.load(out / r["npz"])
        loud = z["loudness_db"]
        f = frame_count(r["n_samples"])
        t = (np.arange(f) + 0.5) / FPS * SAMPLE_RATE
        lab = [PHONES[i] for i in z["frame_phone"]]
        segs = _segments(z)
        vowel = [k for k, l in enumerate(lab) if l in VOWELS]
        pause = [k for k, x in enumerate(t) for s in segs
                 if s.label == SIL and s.end - s.start > 0.25 * SAMPLE_RATE and s.start + 0.08 * SAMPLE_RATE < x <
                 s.end - 0.08 * SAMPLE_RATE]
        if vowel and pause:
            by_backend.setdefault(r["backend"], []).append(np.median(loud[vowel]) - np.median(loud[pause]))
    assert set(by_backend) >= BACKENDS
    for backend, gaps in by_backend.items():
        assert min(gaps) > 15.0, (backend, gaps)


def test_direct_synthesis_timing_per_backend():
    text = "Maybe the people will remember it."
    words = text.lower().replace(".", "").split()
    for vid in ("mbrola-us1", "mbrola-en1", "flite-kal", "flite-slt", "festival-kal", "festival-rab",
                "festival-slt", "espeak-us-m3", "piper-joe"):
        syn = synthesize(get_voice(vid), text, words)
        assert syn.residual_ms <= 10.0, vid
        assert syn.phones[-1].end == len(syn.audio)
        labels = [p.label for p in syn.phones if p.label != SIL]
        assert labels[:3] == ["M", "EY", "B"], (vid, labels[:6])


def test_closure_at_every_bilabial(tiny):
    out, _, rows, _ = tiny
    n_bilabials = 0
    for r in rows:
        z = np.load(out / r["npz"])
        sealed = lips_sealed(z["expression"])
        for s in _segments(z):
            if s.label in BILABIALS:
                n_bilabials += 1
                assert all(sealed[f] for f in closure_frames(s, r["n_frames"])), (r["id"], s)
        lab = [PHONES[i] for i in z["frame_phone"]]
        open_v = [k for k, l in enumerate(lab) if l in ("AA", "AE", "AY", "AW")]
        if open_v:
            assert sealed[open_v].mean() < 0.2, r["id"]
    assert n_bilabials >= 10


def test_arrays_and_manifest(tiny):
    out, _, rows, _ = tiny
    phoneset = json.loads((out / "phoneset.json").read_text())
    assert phoneset["phones"] == list(PHONES) and len(phoneset["arkit_names"]) == 52
    for r in rows:
        z = np.load(out / r["npz"], allow_pickle=False)
        T = r["n_frames"]
        assert T == frame_count(r["n_samples"])
        assert z["expression"].shape == (T, 52) and z["expression"].dtype == np.float32
        assert 0.0 <= z["expression"].min() and z["expression"].max() <= 1.0
        assert z["pose"].shape == (T, 3) and z["pose"].dtype == np.float32
        assert np.abs(z["pose"]).max() < 45
        assert z["frame_phone"].shape == (T,)
        assert len(z["word_text"]) == r["n_words"] > 0
        assert z["identity"].shape == (8,)
        for key in ("speaker", "persona", "split", "text", "duration_s", "voice", "sentence_id"):
            assert key in r
        if r["split"] != "real":
            assert 2.0 <= r["duration_s"] <= 15.0
            assert r["pause_s"] > 0.1
    personas = json.loads((out / "personas.json").read_text())["personas"]
    assert {p["id"] for p in personas} >= {r["persona"] for r in rows}


def test_byte_identical_for_same_seed(tiny, tmp_path):
    out, _, _, _ = tiny
    other = tmp_path / "again"
    _generate(other, jobs=1)
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    files2 = sorted(p.relative_to(other) for p in other.rglob("*") if p.is_file())
    assert files == files2
    for f in files:
        assert (out / f).read_bytes() == (other / f).read_bytes(), f


def test_other_seed_differs(tmp_path):
    a = make_plan("tiny", 0)
    b = make_plan("tiny", 1)
    assert [p.to_json() for p in a.personas] != [p.to_json() for p in b.personas]


def test_resume_skips_done_work(tiny):
    out, _, rows, _ = tiny
    before = {f: f.read_bytes() for f in out.rglob("*") if f.is_file()}
    report, log = _generate(out, jobs=1)
    assert f"{len(rows)} already done, 0 to make" in log
    after = {f: f.read_bytes() for f in out.rglob("*") if f.is_file()}
    assert before == after


def test_splits_are_disjoint_in_full_plan():
    plan = make_plan("full", 0)
    by_split = {}
    for u in plan.utterances:
        by_split.setdefault(u.split, []).append(u)
    sents = {k: {u.sentence_id for u in v} for k, v in by_split.items()}
    seen_sents = sents["train"] | sents["val"] | sents["adapt"]
    assert not (sents["test"] | sents["adapt_test"]) & seen_sents
    assert not sents["val"] & sents["train"] and not sents["adapt"] & (sents["train"] | sents["val"])
    speakers = {k: {get_voice(u.voice).speaker for u in v if u.voice != "allison"} for k, v in by_split.items()}
    train_side = speakers["train"] | speakers["val"] | speakers["adapt"] | speakers["adapt_test"]
    assert speakers["test"] and not speakers["test"] & train_side
    personas = {k: {u.persona for u in v} for k, v in by_split.items()}
    assert not personas["test"] & (personas["train"] | personas["adapt"])
    assert not personas["adapt"] & personas["train"]
    assert personas["adapt"] == personas["adapt_test"]
    assert personas["val"] <= personas["train"] and personas["real"] <= personas["train"]
    assert len(personas["train"]) >= 200  # the pose database
    kinds = Counter(p.kind for p in plan.personas)
    assert kinds["stylized"] >= 16 and kinds["test"] >= 16
    # a voice is not a persona: personas speak with several voices and voices serve many personas
    per_persona = Counter(len({u.voice for u in by_split["train"] if u.persona == p}) for p in personas["train"])
    assert sum(n >= 3 for n in per_persona.elements()) > 0.8 * len(personas["train"])
    # about 10 s of adaptation audio (estimated) per stylized persona
    for p in personas["adapt"]:
        assert sum(1 for u in by_split["adapt"] if u.persona == p) >= 1


def test_voice_catalogue():
    ids = [v.id for v in voice_catalogue()]
    assert len(ids) == len(set(ids))
    recorded = {v.speaker for v in voice_catalogue() if v.recorded}
    assert recorded >= {"us1", "us2", "us3", "en1", "kal", "awb", "rms", "slt", "joe", "ked", "rab"}
    assert {voice_split(v) for v in voice_catalogue()} == {"train", "test"}
    assert sum(v.backend == "espeak" for v in voice_catalogue()) >= 100


def test_phone_tables_map_into_phone_set():
    for name, table in TABLES.items():
        for sym in table:
            for p in to_arpabet(sym, name):
                assert p in PHONES


def test_bad_input_is_reported_and_the_run_goes_on(tmp_path, monkeypatch):
    import adamesh_train.corpus.tts as tts

    def broken(*a, **k):
        raise tts.TTSError("flite crashed (simulated)")
    monkeypatch.setattr(tts, "synth_flite", broken)
    plan = make_plan("tiny", 0, real=False)
    persona = plan.personas[0].id
    specs = [("ok-1", "mbrola-us1", "Maybe we should go home now."),
             ("bad-voice", "no-such-voice", "Maybe we should go home now."),
             ("bad-empty", "mbrola-us1", "   "),
             ("bad-tts", "flite-slt", "Maybe we should go home now."),
             ("bad-word", "mbrola-us1", "Xqzzy blorf wumpus."),
             ("ok-2", "espeak-us-m3", "Yes, I think that is right.")]
    plan.utterances = [UttSpec(id=i, split="custom", persona=persona, voice=v, text=t, seed=k)
                       for k, (i, v, t) in enumerate(specs)]
    buf = io.StringIO()
    with redirect_stdout(buf):
        report = run_plan(plan, tmp_path, jobs=1, log=sys.stdout)
    assert report["utterances"] == 2 and report["failed"] == 4
    assert report["failed_by_error"] == {"TTSError": 1, "TextError": 2, "UnknownVoiceError": 1}
    fails = {json.loads(l)["id"]: json.loads(l) for l in (tmp_path / "failures.jsonl").read_text().splitlines()}
    assert "unknown voice 'no-such-voice'" in fails["bad-voice"]["message"]
    assert "empty text" in fails["bad-empty"]["message"]
    assert "simulated" in fails["bad-tts"]["message"]
    assert "xqzzy" in fails["bad-word"]["message"]
    assert "FAILED bad-voice" in buf.getvalue() and "failures by reason" in buf.getvalue()


def test_cli_unknown_voice_and_plot(tmp_path):
    out = tmp_path / "c"
    r = subprocess.run([sys.executable, "-m", "adamesh_train.corpus", "--size", "tiny", "--out", str(out),
                        "--voices", "bogus,mbrola-us1,espeak-us-m3,flite-rms", "--no-real", "--limit", "3"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "unknown voice 'bogus'" in r.stderr
    rows = [json.loads(l) for l in (out / "manifest.jsonl").read_text().splitlines()]
    assert len(rows) == 3 and {x["voice"] for x in rows} <= {"mbrola-us1", "espeak-us-m3", "flite-rms"}
    png = tmp_path / "u.png"
    r = subprocess.run([sys.executable, "-m", "adamesh_train.corpus", "plot", "--corpus", str(out), "--utt",
                        rows[0]["id"], "--out", str(png)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000


def test_allison_transcripts_from_file_names():
    from adamesh_train.corpus.allison import filename_transcript
    assert filename_transcript(Path("digits/h-8.wav")) == "eighth"
    assert filename_transcript(Path("digits/13.wav")) == "thirteen"
    assert filename_transcript(Path("digits/mon-11.wav")) == "december"
    assert filename_transcript(Path("digits/day-0.wav")) == "sunday"
    assert filename_transcript(Path("phonetic/k_p.wav")) == "kilo"
    assert filename_transcript(Path("letters/b.wav")) == "b"
    assert filename_transcript(Path("goodbye.wav")) == "goodbye"
    assert filename_transcript(Path("vm-rec-name.wav")) is None


def test_sizes_documented():
    assert set(SIZES) == {"tiny", "small", "full"}


def test_dataset_reader(tiny):
    from adamesh_train.corpus.dataset import frame_labels, load_manifest, load_personas, load_utterance
    out, _, rows, _ = tiny
    assert len(load_manifest(out)) == len(rows)
    train = load_manifest(out, "train")
    assert train and all(r["split"] == "train" for r in train)
    personas = load_personas(out)
    r = train[0]
    u = load_utterance(out, r)
    assert len(u["audio"]) == r["n_samples"]
    assert np.array_equal(frame_labels(u, r["n_samples"], 25), u["frame_phone"])
    lab50 = frame_labels(u, r["n_samples"], 50)
    assert len(lab50) == int(np.ceil(r["n_samples"] / 320))
    assert np.allclose(personas[r["persona"]].identity, u["identity"], atol=1e-5)


def test_allison_reference_transcripts_are_checked_against_the_recording():
    from adamesh_train.corpus.align import SphinxAligner
    from adamesh_train.corpus.allison import REFERENCE_MARGIN, reference_transcripts, transcript
    from adamesh_train.corpus.audio import read_wav, resample
    from adamesh_train.corpus.plan import ALLISON_DIR
    from adamesh_train.corpus.text import lexicon
    ref = reference_transcripts()
    assert len(ref) > 200
    assert ref["vm-intro"] == "please leave your message after the tone when done hang up or press the pound key"
    assert all(w in lexicon() for t in ref.values() for w in t.split())
    x, sr = read_wav(ALLISON_DIR / "vm-intro.wav")
    x = resample(x, sr)
    aligner = SphinxAligner()
    right = aligner.score(x, ref["vm-intro"].split())
    wrong = aligner.score(x, "we had a number to be blacklisted now please".split())
    assert right > wrong + 2 * REFERENCE_MARGIN  # measured: -19 against -58 per frame
    assert aligner.score(x, []) == float("-inf")
    assert transcript(Path("vm-intro.wav"), x, aligner) == (ref["vm-intro"], "reference")
    assert transcript(Path("digits/13.wav"), x, aligner) == ("thirteen", "filename")  # the file name wins
