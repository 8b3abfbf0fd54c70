"""Word segmentation and forced alignment.

- `assign_words`: for voices that report phones but not words (mbrola, flite, espeak-ng), splits the timed phone
  sequence into the sentence's words by dynamic programming against cmudict pronunciations. Phone times stay as
  the synthesizer reported them; only the word grouping is inferred.
- `SphinxAligner`: pocketsphinx forced alignment (words and phones in 10 ms frames) and transcription, used for
  the piper voice and for the real Allison prompts.
"""
from __future__ import annotations

import numpy as np

from .isolate import run_isolated
from .phones import SIL, VOWELS, Segment, normalize_segments
from .text import lexicon

_VOWELS = frozenset(VOWELS)


class AlignmentError(RuntimeError):
    """Words or phones could not be aligned to the audio or to the text."""


def _sub_cost(a: str, b: str) -> float:
    if a == b:
        return 0.0
    if (a in _VOWELS) == (b in _VOWELS):
        return 0.6
    return 1.0


def _span_costs(seq: list[str], i: int, prons, max_len: int) -> np.ndarray:
    """costs[j] = min edit distance between seq[i:i+j] and any pronunciation, j = 1..max_len (inf if past the
    end or across a pause)."""
    costs = np.full(max_len + 1, np.inf)
    for pron in prons:
        m = len(pron)
        prev = np.arange(m + 1, dtype=float)  # row for j = 0
        for j in range(1, max_len + 1):
            k = i + j - 1
            if k >= len(seq) or seq[k] == SIL:
                break
            cur = np.empty(m + 1)
            cur[0] = j
            for q in range(1, m + 1):
                cur[q] = min(prev[q] + 1, cur[q - 1] + 1, prev[q - 1] + _sub_cost(seq[k], pron[q - 1]))
            prev = cur
            costs[j] = min(costs[j], cur[m])
    return costs


def assign_words(phones: list[Segment], words: list[str]) -> list[tuple[str, int, int]]:
    """Groups phones into words. Returns (word, start_sample, end_sample) per word. Pauses never fall inside a
    word. Raises AlignmentError when the phones do not fit the words (e.g. the voice read the text differently)."""
    lex = lexicon()
    seq = [p.label for p in phones]
    n_w = len(words)
    if n_w == 0:
        raise AlignmentError("no words to align")
    prons = []
    for w in words:
        if w not in lex:
            raise AlignmentError(f"word {w!r} is not in the lexicon")
        prons.append(lex[w])
    n = len(seq)
    inf = float("inf")
    best = np.full((n_w + 1, n + 1), inf)
    back = np.zeros((n_w + 1, n + 1), dtype=np.int64)
    best[0, 0] = 0.0
    # pauses may be skipped between words at no cost
    for i in range(n):
        if seq[i] == SIL and best[0, i] < inf:
            best[0, i + 1] = best[0, i]
            back[0, i + 1] = -1
    for w in range(n_w):
        max_len = max(len(p) for p in prons[w]) + 3
        for i in range(n):
            if best[w, i] == inf or seq[i] == SIL:
                continue
            costs = _span_costs(seq, i, prons[w], max_len)
            for j in range(1, min(max_len, n - i) + 1):
                c = best[w, i] + costs[j]
                if c < best[w + 1, i + j]:
                    best[w + 1, i + j] = c
                    back[w + 1, i + j] = i
        for i in range(n):  # trailing pauses after word w
            if seq[i] == SIL and best[w + 1, i] < inf and best[w + 1, i] < best[w + 1, i + 1]:
                best[w + 1, i + 1] = best[w + 1, i]
                back[w + 1, i + 1] = -1
    if best[n_w, n] == inf:
        raise AlignmentError(f"cannot split {n} phones into {n_w} words")
    n_real = sum(1 for s in seq if s != SIL)
    if best[n_w, n] > 0.45 * n_real + 2:
        raise AlignmentError(f"phones do not match the text (edit cost {best[n_w, n]:.1f} for {n_real} phones)")
    spans = []
    w, j = n_w, n
    while w > 0:
        i = back[w, j]
        if i == -1:
            j -= 1
            continue
        spans.append((words[w - 1], phones[i].start, phones[j - 1].end))
        w, j = w - 1, i
    return spans[::-1]


class SphinxAligner:
    """pocketsphinx 5 with the CMU en-us model that ships in its wheel. Both decoders are set up once; every
    transcription and alignment runs in a forked child (corpus.isolate), so the decoders never carry state from
    one utterance to the next and results do not depend on processing order."""

    def __init__(self):
        from pocketsphinx import Decoder  # optional (requirements-corpus.txt): only the aligner needs it
        # batch cepstral mean normalization: each utterance on its own. Wide beams for alignment: with the
        # default ones the forced-alignment search often prunes the only path (telephone speech, fast endings).
        self._align = Decoder(samprate=16000, loglevel="FATAL", cmn="batch", beam=1e-80, wbeam=1e-60,
                              pbeam=1e-80)
        self._asr = Decoder(samprate=16000, loglevel="FATAL", cmn="batch")

    @staticmethod
    def _pcm(audio: np.ndarray) -> bytes:
        return np.clip(np.round(audio * 32767), -32768, 32767).astype("<i2").tobytes()

    def transcribe(self, audio: np.ndarray) -> str:
        """Best hypothesis of the default en-us language model ('' if nothing was recognized)."""
        return run_isolated(self._transcribe, audio)

    def _transcribe(self, audio: np.ndarray) -> str:
        d = self._asr
        d.start_utt()
        d.process_raw(self._pcm(audio), full_utt=True)
        d.end_utt()
        hyp = d.hyp()
        return hyp.hypstr.strip() if hyp is not None else ""

    def align(self, audio: np.ndarray, words: list[str]) -> tuple[list[Segment], list[tuple[str, int, int]]]:
        """Phones (tiling the whole audio) and words, in samples at 16 kHz."""
        if not words:
            raise AlignmentError("no words to align")
        try:
            return run_isolated(self._align_here, audio, words)
        except AlignmentError:
            raise
        except Exception as e:  # noqa: BLE001 - the child died or failed unexpectedly
            raise AlignmentError(f"pocketsphinx alignment failed: {e}") from e

    def score(self, audio: np.ndarray, words: list[str]) -> float:
        """Acoustic score per 10 ms frame of the forced alignment of `words` (pocketsphinx's log units, higher is
        better; -inf when no alignment is found). Compares transcripts of one recording, not recordings."""
        if not words:
            return float("-inf")
        try:
            return run_isolated(self._score_here, audio, words)
        except Exception:  # noqa: BLE001 - no alignment: the transcript explains nothing
            return float("-inf")

    def _score_here(self, audio: np.ndarray, words: list[str]) -> float:
        alignment = self._run_alignment(audio, words)
        if alignment is None:
            return float("-inf")
        entries = list(alignment)
        frames = sum(w.duration for w in entries)
        return float(sum(w.score for w in entries)) / max(frames, 1)

    def _run_alignment(self, audio: np.ndarray, words: list[str]):
        d = self._align
        pcm = self._pcm(audio)
        d.set_align_text(" ".join(words))
        d.start_utt()
        d.process_raw(pcm, full_utt=True)
        d.end_utt()
        d.set_alignment()
        d.start_utt()
        d.process_raw(pcm, full_utt=True)
        d.end_utt()
        return d.get_alignment()

    def _align_here(self, audio: np.ndarray, words: list[str]):
        try:
            alignment = self._run_alignment(audio, words)
        except RuntimeError as e:
            raise AlignmentError(f"pocketsphinx alignment failed: {e}") from e
        if alignment is None:
            raise AlignmentError("pocketsphinx found no alignment")
        raw, out_words = [], []
        for word in alignment:
            name = word.name.split("(")[0]
            ph = [(p.name, p.start * 160, (p.start + p.duration) * 160) for p in word]
            raw.extend(ph)
            if name not in ("<sil>", "<s>", "</s>", "[NOISE]") and ph:
                out_words.append((name, ph[0][1], ph[-1][2]))
        if len(out_words) != len(words):
            raise AlignmentError(f"pocketsphinx aligned {len(out_words)} of {len(words)} words")
        segs = normalize_segments(raw, "sphinx")
        if not segs:
            raise AlignmentError("pocketsphinx returned no phones")
        if segs[0].start > 0:
            segs.insert(0, Segment(SIL, 0, segs[0].start))
        return segs, out_words
