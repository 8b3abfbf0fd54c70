"""Making utterances: synthesis (or a real recording), alignment, tracks, files; and the parallel, resumable
run over a plan with its report."""
from __future__ import annotations

import json
import multiprocessing as mp
import sys
import time
import traceback
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from ..arkit import ARKIT_NAMES, FPS, POSE_NAMES, SAMPLE_RATE
from .align import AlignmentError, SphinxAligner, assign_words
from .allison import transcript
from .audio import f0_track, frame_count, loudness_db, normalize_level, read_wav, resample, wav_bytes
from .expression import expression_track
from .personas import Persona
from .phones import PHONE_INDEX, PHONES, SIL, Segment, check_contiguous
from .plan import ALLISON_DIR, Plan, UttSpec, voice_split
from .pose import pose_track
from .prosody import find_accents, find_cues
from .text import TextError, lexicon, sentence_info, tokenize
from .tts import TTSError, UnknownVoiceError, _close, get_voice, synthesize, voice_catalogue
from .writer import json_bytes, jsonl_bytes, npz_bytes, write_atomic

MIN_SECONDS, MAX_SECONDS = 2.0, 15.0
FORMAT_VERSION = 1


class DurationError(ValueError):
    """The utterance is outside the corpus' 2-15 s range."""


_EXPECTED = (TTSError, TextError, AlignmentError, UnknownVoiceError, DurationError)
_aligner: SphinxAligner | None = None


def _pad(audio: np.ndarray, phones: list[Segment], words, lead: float, tail: float):
    a, b = int(round(lead * SAMPLE_RATE)), int(round(tail * SAMPLE_RATE))
    x = np.concatenate([np.zeros(a, np.float32), audio, np.zeros(b, np.float32)])
    segs = [Segment(p.label, p.start + a, p.end + a) for p in phones]
    if a:
        if segs[0].label == SIL:
            segs[0] = Segment(SIL, 0, segs[0].end)
        else:
            segs.insert(0, Segment(SIL, 0, a))
    if b:
        if segs[-1].label == SIL:
            segs[-1] = Segment(SIL, segs[-1].start, len(x))
        else:
            segs.append(Segment(SIL, segs[-1].end, len(x)))
    return x, segs, [(w, s + a, e + a) for w, s, e in words]


def _speech(spec: UttSpec):
    """Audio, phones, words, text and voice facts for one spec."""
    global _aligner
    rng = np.random.default_rng([spec.seed, 1])
    if spec.split == "real":
        x, sr = read_wav(spec.wav_in)
        x = resample(x, sr)
        if _aligner is None:
            _aligner = SphinxAligner()
        text, source = transcript(Path(spec.wav_in).relative_to(ALLISON_DIR), x, _aligner)
        words = tokenize(text)
        if not words:
            raise AlignmentError("no transcript: pocketsphinx recognized no words")
        phones, wsegs = _aligner.align(x, words)
        phones = _closed(phones, len(x))
        x = normalize_level(x, spec.rms_db, rng)
        facts = dict(voice="allison", speaker="allison", backend="recorded", sex="F", accent="en-us",
                     alignment="pocketsphinx", residual_ms=0.0, end_offset_ms=0.0, tempo=1.0, pitch=1.0,
                     transcript_source=source)
        return x, phones, wsegs, text, facts
    voice = get_voice(spec.voice)
    text = " ".join(spec.text.split())
    words = tokenize(text)
    if not words:
        raise TextError(f"empty text: no words in {spec.text!r}")
    unknown = [w for w in words if w not in lexicon()]
    if unknown:
        raise TextError(f"words not in the lexicon: {', '.join(unknown[:5])}")
    syn = synthesize(voice, text, words, spec.tempo, spec.pitch)
    wsegs = syn.words
    if wsegs is None or [w for w, _, _ in wsegs] != words:
        wsegs = assign_words(syn.phones, words)
    x, phones, wsegs = _pad(syn.audio, syn.phones, wsegs, spec.pad_lead, spec.pad_tail)
    x = normalize_level(x, spec.rms_db, rng)
    facts = dict(voice=voice.id, speaker=voice.speaker, backend=voice.backend, sex=voice.sex,
                 accent=voice.accent, alignment=syn.alignment, residual_ms=round(syn.residual_ms, 3),
                 end_offset_ms=round(syn.end_offset_ms, 3),
                 tempo=syn.tempo_applied, pitch=spec.pitch)
    return x, phones, wsegs, text, facts


def _closed(phones: list[Segment], n: int) -> list[Segment]:
    segs, _, _ = _close(phones, n)
    return segs


def make_utterance(spec: UttSpec, persona: Persona, out: Path) -> dict:
    """Writes wav/<split>/<id>.wav and arrays/<split>/<id>.npz; returns the manifest row."""
    x, phones, wsegs, text, facts = _speech(spec)
    n = len(x)
    check_contiguous(phones, n)
    dur = n / SAMPLE_RATE
    if spec.split != "real" and not MIN_SECONDS <= dur <= MAX_SECONDS:
        raise DurationError(f"{dur:.2f} s is outside {MIN_SECONDS:g}-{MAX_SECONDS:g} s")
    n_frames = frame_count(n)
    loud = loudness_db(x, n_frames)
    f0 = f0_track(x, n_frames)
    info = sentence_info(text)
    accents = find_accents(phones, wsegs, f0, loud)
    cues = find_cues(wsegs, spec.text or text, info.question)
    rng = np.random.default_rng([spec.seed, 2])
    expr, blinks = expression_track(phones, n_frames, loud, accents, persona.expression, persona.identity, rng)
    pose, events = pose_track(phones, n_frames, loud, accents, cues, persona.pose, rng)

    frame_t = (np.arange(n_frames) + 0.5) / FPS * SAMPLE_RATE
    ends = np.array([p.end for p in phones])
    frame_phone = np.array([PHONE_INDEX[phones[i].label] for i in
                            np.clip(np.searchsorted(ends, frame_t, side="right"), 0, len(phones) - 1)], np.int16)
    ev = [("blink", b, b + 0.3, 1.0) for b in blinks] + [(e.kind, e.start, e.end, e.amplitude) for e in events]
    ev.sort(key=lambda e: (e[1], e[0]))
    arrays = {
        "expression": expr, "pose": pose, "frame_phone": frame_phone,
        "phone_id": np.array([PHONE_INDEX[p.label] for p in phones], np.int16),
        "phone_start": np.array([p.start for p in phones], np.int32),
        "phone_end": np.array([p.end for p in phones], np.int32),
        "word_text": np.array([w for w, _, _ in wsegs], dtype="<U32"),
        "word_start": np.array([s for _, s, _ in wsegs], np.int32),
        "word_end": np.array([e for _, _, e in wsegs], np.int32),
        "loudness_db": loud, "f0_hz": f0,
        "accent_time": np.array([a.time for a in accents], np.float32),
        "accent_strength": np.array([a.strength for a in accents], np.float32),
        "event_kind": np.array([e[0] for e in ev], dtype="<U8"),
        "event_start": np.array([e[1] for e in ev], np.float32),
        "event_end": np.array([e[2] for e in ev], np.float32),
        "event_amplitude": np.array([e[3] for e in ev], np.float32),
        "identity": np.array(persona.identity, np.float32),
    }
    wav_rel = f"wav/{spec.split}/{spec.id}.wav"
    npz_rel = f"arrays/{spec.split}/{spec.id}.npz"
    write_atomic(out / wav_rel, wav_bytes(x))
    write_atomic(out / npz_rel, npz_bytes(arrays))
    speech = sum(p.end - p.start for p in phones if p.label != SIL) / SAMPLE_RATE
    row = dict(id=spec.id, split=spec.split, persona=persona.id, persona_kind=persona.kind, text=text,
               sentence_id=spec.sentence_id, source=spec.source, question=info.question, negation=info.negation,
               affirmation=info.affirmation, duration_s=round(dur, 4), speech_s=round(speech, 4),
               pause_s=round(dur - speech, 4), n_samples=n, n_frames=n_frames, n_phones=len(phones),
               n_words=len(wsegs), n_accents=len(accents), wav=wav_rel, npz=npz_rel, seed=spec.seed,
               emotion=persona.expression.emotion, pose_archetype=persona.pose.archetype, **facts)
    return row


# --- running a plan ---------------------------------------------------------------------------------------
_STATE: dict = {}


def _work(spec: UttSpec):
    out = _STATE["out"]
    persona = _STATE["personas"].get(spec.persona)
    t0 = time.perf_counter()
    try:
        if persona is None:
            raise TextError(f"unknown persona {spec.persona!r}")
        row = make_utterance(spec, persona, out)
        write_atomic(out / "meta" / f"{spec.id}.json", json_bytes(row))
        return spec.id, row, None, time.perf_counter() - t0
    except _EXPECTED as e:
        return spec.id, None, {"id": spec.id, "voice": spec.voice, "error": type(e).__name__,
                               "message": str(e)}, time.perf_counter() - t0
    except Exception as e:  # a bug or an unforeseen tool failure: report it, keep going
        return spec.id, None, {"id": spec.id, "voice": spec.voice, "error": type(e).__name__,
                               "message": f"{e}\n{traceback.format_exc(limit=4)}"}, time.perf_counter() - t0


def _init(out: Path, personas: dict):
    _STATE["out"] = out
    _STATE["personas"] = personas


def run_plan(plan: Plan, out: Path, jobs: int = 1, log=sys.stdout) -> dict:
    """Makes every utterance of the plan not already in out/meta, then writes the manifest, personas, voices,
    phone set, failures and report. Returns the report."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    personas = {p.id: p for p in plan.personas}
    rows: dict[str, dict] = {}
    failures: dict[str, dict] = {}
    todo = []
    for s in plan.utterances:
        meta = out / "meta" / f"{s.id}.json"
        if meta.exists() and (out / f"wav/{s.split}/{s.id}.wav").exists() and \
                (out / f"arrays/{s.split}/{s.id}.npz").exists():
            rows[s.id] = json.loads(meta.read_text())
        else:
            todo.append(s)
    t_start = time.time()
    print(f"corpus: {len(plan.utterances)} utterances planned, {len(rows)} already done, {len(todo)} to make, "
          f"{jobs} job(s)", file=log, flush=True)
    for note in plan.notes:
        print(f"corpus: note: {note}", file=log, flush=True)
    _init(out, personas)
    done_audio = 0.0
    if jobs <= 1:
        results = map(_work, todo)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(jobs, initializer=_init, initargs=(out, personas))
        results = pool.imap_unordered(_work, todo, chunksize=1)
    try:
        for k, (uid, row, fail, _dt) in enumerate(results, 1):
            if row is not None:
                rows[uid] = row
                done_audio += row["duration_s"]
            else:
                failures[uid] = fail
                print(f"corpus: FAILED {uid} ({fail['voice']}): {fail['error']}: "
                      f"{fail['message'].splitlines()[0]}", file=log, flush=True)
            if k % 25 == 0 or k == len(todo):
                el = time.time() - t_start
                eta = el / k * (len(todo) - k)
                print(f"corpus: {k}/{len(todo)} made, {len(failures)} failed, {done_audio / 3600:.2f} h of audio "
                      f"in {el / 60:.1f} min, eta {eta / 60:.1f} min", file=log, flush=True)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    ordered = [rows[s.id] for s in plan.utterances if s.id in rows]
    fails = [failures[s.id] for s in plan.utterances if s.id in failures]
    write_atomic(out / "manifest.jsonl", jsonl_bytes(ordered))
    write_atomic(out / "failures.jsonl", jsonl_bytes(fails))
    write_atomic(out / "personas.json", json_bytes(_personas_json(plan, ordered), indent=1))
    write_atomic(out / "voices.json", json_bytes(_voices_json(ordered), indent=1))
    write_atomic(out / "phoneset.json", json_bytes(_phoneset_json(), indent=1))
    report = _report(plan, ordered, fails)
    write_atomic(out / "report.json", json_bytes(report, indent=1))
    wall = time.time() - t_start
    print(f"corpus: done: {report['utterances']} utterances ({report['hours_synthetic']:.3f} h synthetic, "
          f"{report['hours_real']:.3f} h real), {len(fails)} failed, wall {wall / 60:.1f} min this run",
          file=log, flush=True)
    if fails:
        print("corpus: failures by reason: " + ", ".join(f"{k}={v}" for k, v in report["failed_by_error"].items()),
              file=log, flush=True)
    return report


def _personas_json(plan: Plan, rows: list[dict]) -> dict:
    by_p = defaultdict(lambda: defaultdict(list))
    secs = defaultdict(lambda: defaultdict(float))
    for r in rows:
        by_p[r["persona"]][r["split"]].append(r["id"])
        secs[r["persona"]][r["split"]] += r["duration_s"]
    out = []
    for p in plan.personas:
        d = p.to_json()
        d["utterances"] = {k: v for k, v in sorted(by_p[p.id].items())}
        d["seconds"] = {k: round(v, 3) for k, v in sorted(secs[p.id].items())}
        out.append(d)
    return {"format_version": FORMAT_VERSION, "seed": plan.seed, "size": plan.size, "personas": out}


def _voices_json(rows: list[dict]) -> dict:
    n = Counter(r["voice"] for r in rows)
    out = []
    for v in voice_catalogue():
        out.append(dict(id=v.id, backend=v.backend, speaker=v.speaker, sex=v.sex, accent=v.accent,
                        split=voice_split(v), recorded=v.recorded, utterances=n.get(v.id, 0)))
    out.append(dict(id="allison", backend="recorded", speaker="allison", sex="F", accent="en-us", split="real",
                    recorded=True, utterances=n.get("allison", 0)))
    return {"voices": out}


def _phoneset_json() -> dict:
    return {"phones": list(PHONES), "silence": SIL, "arkit_names": list(ARKIT_NAMES), "pose_names": list(POSE_NAMES),
            "fps": FPS, "sample_rate": SAMPLE_RATE, "format_version": FORMAT_VERSION,
            "pose_convention": "degrees; pitch>0 chin down, yaw>0 face turns to the persona's left, roll>0 head "
                               "tilts to the persona's left shoulder",
            "frame_convention": "frame i covers samples [640 i, 640 (i+1)); n_frames = ceil(n_samples / 640)"}


def _offsets(rows: list[dict]) -> dict[str, list[float]]:
    out = defaultdict(list)
    for r in rows:
        if r["split"] != "real":
            out[r["backend"]].append(r["end_offset_ms"])
    return out


def _report(plan: Plan, rows: list[dict], fails: list[dict]) -> dict:
    def agg(key):
        c, h = Counter(), Counter()
        for r in rows:
            c[r[key]] += 1
            h[r[key]] += r["duration_s"]
        return {k: {"utterances": c[k], "hours": round(h[k] / 3600, 4)} for k in sorted(c)}
    synth = [r for r in rows if r["split"] != "real"]
    kinds = Counter(p.kind for p in plan.personas)
    return {
        "size": plan.size, "seed": plan.seed, "planned": len(plan.utterances), "utterances": len(rows),
        "failed": len(fails), "failed_by_error": dict(sorted(Counter(f["error"] for f in fails).items())),
        "hours_synthetic": round(sum(r["duration_s"] for r in synth) / 3600, 4),
        "hours_real": round(sum(r["duration_s"] for r in rows if r["split"] == "real") / 3600, 4),
        "speech_hours_synthetic": round(sum(r["speech_s"] for r in synth) / 3600, 4),
        "by_split": agg("split"), "by_backend": agg("backend"), "by_voice": agg("voice"),
        "by_persona_kind": agg("persona_kind"), "personas": dict(sorted(kinds.items())),
        "pose_personas_in_train": len({r["persona"] for r in rows if r["split"] == "train"}),
        "speakers": sorted({r["speaker"] for r in rows}),
        "max_timing_residual_ms": max((r["residual_ms"] for r in rows), default=0.0),
        "end_offset_ms_by_backend": {b: [round(min(o), 2), round(max(o), 2)]
                                     for b, o in sorted(_offsets(rows).items())},
    }
