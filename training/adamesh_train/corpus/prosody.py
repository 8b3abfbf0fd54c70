"""What the face reacts to, found from the audio and the words: pitch accents (F0 peaks on content words) and
the semantic cues for head motion (affirmation and negation words, questions)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arkit import FPS, SAMPLE_RATE
from .phones import SIL, VOWELS, Segment, FUNCTION_WORDS
from .text import word_cue

_VOWELS = frozenset(VOWELS)


@dataclass(frozen=True)
class Accent:
    time: float  # seconds, the F0 peak
    strength: float  # 0..1


@dataclass(frozen=True)
class Cue:
    kind: str  # "affirm" | "negate" | "question"
    start: float  # seconds
    end: float


def _semitones(f0: np.ndarray, ref: float) -> np.ndarray:
    return np.where(f0 > 0, 12 * np.log2(np.maximum(f0, 1) / ref), np.nan)


def find_accents(phones: list[Segment], words: list[tuple[str, int, int]], f0: np.ndarray,
                 loud: np.ndarray) -> list[Accent]:
    """A content word is accented when its vowels carry an F0 peak above the utterance median and a loud
    syllable; strength grows with both. The strongest word of every phrase (between pauses) is accented if it
    shows any prominence at all."""
    voiced = f0[f0 > 0]
    if len(voiced) < 5:
        return []
    st = _semitones(f0, float(np.median(voiced)))
    speech = np.array([p.label != SIL for p in phones])
    ref_loud = float(np.percentile(loud, 90))
    cands = []  # (phrase index, score, time)
    phrase = 0
    last_end = 0
    for word, ws, we in words:
        gap = [p for p in phones if p.label == SIL and p.start >= last_end and p.end <= ws and
               p.end - p.start > SAMPLE_RATE * 0.12]
        if gap:
            phrase += 1
        last_end = we
        if word in FUNCTION_WORDS:
            continue
        vowels = [p for p in phones if p.label in _VOWELS and p.start >= ws and p.end <= we]
        best = None
        for v in vowels:
            a, b = int(v.start / SAMPLE_RATE * FPS), int(np.ceil(v.end / SAMPLE_RATE * FPS))
            seg = st[a:b]
            if seg.size == 0 or np.all(np.isnan(seg)):
                continue
            k = int(np.nanargmax(seg))
            peak = float(seg[k])
            level = float(loud[a:b].max()) - ref_loud
            score = float(np.clip((peak + 0.5) / 4.0, 0, 1) * np.clip((level + 15) / 12, 0, 1))
            if best is None or score > best[0]:
                best = (score, (a + k + 0.5) / FPS)
        if best is not None:
            cands.append((phrase, best[0], best[1]))
    del speech
    out = []
    for ph in sorted({c[0] for c in cands}):
        group = [c for c in cands if c[0] == ph]
        top = max(group, key=lambda c: c[1])
        for c in group:
            if c[1] >= 0.35 or (c is top and c[1] >= 0.1):
                out.append(Accent(round(c[2], 4), round(min(1.0, c[1] * 1.3), 4)))
    return sorted(out, key=lambda a: a.time)


def find_cues(words: list[tuple[str, int, int]], text: str, question: bool) -> list[Cue]:
    out = []
    for word, ws, we in words:
        kind = word_cue(word, text)
        if kind:
            out.append(Cue(kind, ws / SAMPLE_RATE, we / SAMPLE_RATE))
    if question and words:
        # the last words of a question (about the final 1.2 s of speech)
        end = words[-1][2] / SAMPLE_RATE
        out.append(Cue("question", max(words[0][1] / SAMPLE_RATE, end - 1.2), end))
    return out
