"""Transcripts for the recorded Allison prompts (Debian asterisk-core-sounds-en-wav, which ships no text).

Where the file name says what is spoken (digits, ordinals, months, weekdays, letters, the phonetic alphabet and
single-word prompts) that is the transcript ("filename"). Otherwise, where the Asterisk prompt list gives the
prompt's text (`allison_transcripts.tsv`, see its header), that text is the transcript, checked against the
recording: its forced alignment must not score much worse per frame than the forced alignment of the recognizer's
own hypothesis (`REFERENCE_MARGIN`; a prompt re-recorded with other words scores far worse). Checked: "reference";
failing the check: "reference-unconfirmed" (kept, not reliable); a text the aligner cannot place at all falls
back to the hypothesis. Otherwise pocketsphinx's en-us language model
transcribes the prompt ("asr"); when at least two words of the file name all turn up, in order, in a hypothesis
not much longer than the name, the transcript is marked "asr+filename" (confirmed). The prompts are 8 kHz
telephone recordings and the en-us model is wideband, so plain "asr" transcripts are often wrong: the manifest
keeps `transcript_source` so a consumer can filter.
"""
from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

from .text import lexicon, tokenize

_NUM = {0: "zero", 1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight",
        9: "nine", 10: "ten", 11: "eleven", 12: "twelve", 13: "thirteen", 14: "fourteen", 15: "fifteen",
        16: "sixteen", 17: "seventeen", 18: "eighteen", 19: "nineteen", 20: "twenty", 30: "thirty", 40: "forty",
        50: "fifty", 60: "sixty", 70: "seventy", 80: "eighty", 90: "ninety"}
_ORD = {1: "first", 2: "second", 3: "third", 4: "fourth", 5: "fifth", 6: "sixth", 7: "seventh", 8: "eighth",
        9: "ninth", 10: "tenth", 11: "eleventh", 12: "twelfth", 13: "thirteenth", 14: "fourteenth",
        15: "fifteenth", 16: "sixteenth", 17: "seventeenth", 18: "eighteenth", 19: "nineteenth", 20: "twentieth",
        30: "thirtieth", 40: "fortieth", 50: "fiftieth", 60: "sixtieth", 70: "seventieth", 80: "eightieth",
        90: "ninetieth"}
_MONTHS = "january february march april may june july august september october november december".split()
_DAYS = "sunday monday tuesday wednesday thursday friday saturday".split()
_NATO = dict(zip("abcdefghijklmnopqrstuvwxyz", """alpha bravo charlie delta echo foxtrot golf hotel india juliet kilo
lima mike november oscar papa quebec romeo sierra tango uniform victor whiskey xray yankee zulu""".split()))
_NATO["9"] = "niner"
_PREFIXES = {"vm", "conf", "confbridge", "agent", "dir", "demo", "pbx", "priv", "privacy", "queue", "spy", "tt", "pm",
             "ss", "auth", "astcc", "call", "fwd"}
SKIP_DIRS = ("silence",)
TRANSCRIPTS_TSV = Path(__file__).with_name("allison_transcripts.tsv")
# Per-frame score (pocketsphinx log units) by which the reference text's forced alignment may trail that of the
# recognizer's hypothesis. Measured on the 236 listed prompts: 209 texts align; 204 trail by less than 10 (most by
# 0-8: the wideband recognizer fits the 8 kHz audio with wrong words that score well), 5 by 11.8-35 (e.g.
# conf-roll-callcomplete, whose recording says more than the list); a deliberately wrong text trails by ~40.
REFERENCE_MARGIN = 10.0


@lru_cache(maxsize=1)
def reference_transcripts() -> dict[str, str]:
    """Prompt path (relative, '/'-separated, no .wav) -> its words, from allison_transcripts.tsv."""
    out: dict[str, str] = {}
    for n, line in enumerate(TRANSCRIPTS_TSV.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        key, sep, text = line.partition("\t")
        words = tokenize(text)
        if not sep or not key or not words:
            raise ValueError(f"{TRANSCRIPTS_TSV}:{n}: expected 'path<TAB>words'")
        out[key] = " ".join(words)
    return out


def filename_transcript(rel: Path) -> str | None:
    """The transcript implied by the file name (relative to the Allison folder), or None."""
    parts = rel.with_suffix("").parts
    folder, stem = (parts[0], parts[-1]) if len(parts) > 1 else ("", parts[0])
    lex = lexicon()
    if folder == "digits":
        m = re.fullmatch(r"(h-)?(\d+)", stem)
        if m:
            n = int(m.group(2))
            table = _ORD if m.group(1) else _NUM
            return table.get(n)
        m = re.fullmatch(r"(mon|day)-(\d+)", stem)
        if m:
            names = _MONTHS if m.group(1) == "mon" else _DAYS
            i = int(m.group(2))
            return names[i] if i < len(names) else None
        if stem.startswith("h-"):
            word = stem[2:] + "th"
            return word if word in lex else None
        stem = {"a-m": "a m", "p-m": "p m", "oclock": "o'clock"}.get(stem, stem)
    elif folder == "letters":
        if stem.startswith("ascii"):
            return None
        stem = {"exclaimation-point": "exclamation point"}.get(stem, stem)
    elif folder == "phonetic":
        return _NATO.get(stem.split("_")[0])
    words = tokenize(stem.replace("-", " ").replace("_", " "))
    if not words or any(w not in lex for w in words):
        return None
    if folder in ("digits", "letters") or len(words) == 1:
        return " ".join(words)
    return None


def name_words(rel: Path) -> list[str]:
    """Dictionary words of the file name without the module prefixes (vm-, conf-, ...)."""
    words = tokenize(rel.stem.replace("-", " ").replace("_", " "))
    lex = lexicon()
    return [w for w in words if w not in _PREFIXES and w in lex]


def _is_subsequence(needle: list[str], hay: list[str]) -> bool:
    it = iter(hay)
    return all(any(w == h for h in it) for w in needle)


def transcript(rel: Path, audio, aligner) -> tuple[str, str]:
    """(text, source) for one prompt; text is '' when nothing usable was found."""
    fixed = filename_transcript(rel)
    if fixed:
        return fixed, "filename"
    hyp = aligner.transcribe(audio)
    words = [w for w in tokenize(hyp) if w in lexicon()]
    ref = reference_transcripts().get("/".join(rel.with_suffix("").parts))
    if ref:
        s_ref = aligner.score(audio, ref.split())
        s_hyp = aligner.score(audio, words) if words else float("-inf")
        if s_ref > float("-inf"):  # otherwise the aligner cannot place the text at all: use the hypothesis
            return ref, "reference" if s_ref >= s_hyp - REFERENCE_MARGIN else "reference-unconfirmed"
    if not words:
        return "", "asr"
    named = name_words(rel)
    confirmed = len(named) >= 2 and len(words) <= 2 * len(named) + 2 and _is_subsequence(named, words)
    source = "asr+filename" if confirmed else "asr"
    return " ".join(words), source
