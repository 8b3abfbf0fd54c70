"""Sentence sources: Debian fortunes filtered to speakable English, and generated prompts rich in questions,
negations and affirmations. Also the pronunciation lexicon (cmudict from the pocketsphinx wheel), tokenization,
the semantic cue words that drive head motion, and the hash-based sentence split.
"""
from __future__ import annotations

import hashlib
import os
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..common import hash_fraction

FORTUNE_DIR = Path("/usr/share/games/fortunes")
# Collections with mostly prose; art, code, foreign-language and taste-sensitive files are left out.
FORTUNE_FILES = ("cookie", "education", "food", "fortunes", "humorists", "kids", "law", "literature", "love",
                 "magic", "medicine", "miscellaneous", "news", "people", "pets", "platitudes", "politics",
                 "science", "songs-poems", "sports", "wisdom", "work")
MIN_WORDS, MAX_WORDS = 5, 32

AFFIRM_WORDS = frozenset("""yes yeah yep yup sure okay absolutely exactly indeed certainly definitely agree agreed
correct right""".split())
NEGATE_WORDS = frozenset("""no not never nope nothing nobody none neither nor nowhere cannot don't doesn't didn't
can't won't isn't aren't wasn't weren't shouldn't wouldn't couldn't haven't hasn't hadn't""".split())

_TOKEN = re.compile(r"[A-Za-z]+(?:'[A-Za-z]+)?")
_ALLOWED = re.compile(r"^[A-Za-z ,.;:!?']+$")


class TextError(ValueError):
    """A sentence that cannot be spoken by the corpus (empty, unknown words, ...)."""


def tokenize(text: str) -> list[str]:
    """Lower-case word tokens, apostrophes kept inside words."""
    return [t.lower() for t in _TOKEN.findall(text)]


def lexicon_path() -> Path:
    from pocketsphinx import get_model_path  # optional (requirements-corpus.txt)
    return Path(get_model_path()) / "en-us" / "cmudict-en-us.dict"


@lru_cache(maxsize=1)
def lexicon() -> dict[str, tuple[tuple[str, ...], ...]]:
    """cmudict: word -> pronunciations (ARPAbet without stress)."""
    prons: dict[str, list[tuple[str, ...]]] = {}
    with open(lexicon_path(), encoding="utf-8") as f:
        for line in f:
            parts = line.split()
            if len(parts) < 2:
                continue
            word = re.sub(r"\(\d+\)$", "", parts[0])
            prons.setdefault(word, []).append(tuple(re.sub(r"\d", "", p) for p in parts[1:]))
    return {w: tuple(p) for w, p in prons.items()}


def speakable(text: str) -> bool:
    """True if every token is a plain dictionary word that all voices read the same way (no digits, acronyms,
    hyphens or symbols)."""
    if not _ALLOWED.match(text) or not text[0].isupper():
        return False
    raw = _TOKEN.findall(text)
    if not MIN_WORDS <= len(raw) <= MAX_WORDS:
        return False
    lex = lexicon()
    for tok in raw:
        if len(tok) > 1 and tok.isupper():
            return False
        if len(tok) > 14 or tok.lower() not in lex:
            return False
    stripped = text.replace(" ", "")
    return not re.search(r"[,.;:!?']{2,}", stripped.replace("...", "."))


def _fortune_sentences(path: Path) -> list[str]:
    text = path.read_text(encoding="latin-1")
    out = []
    for entry in text.split("\n%\n"):
        lines = []
        for line in entry.splitlines():
            if re.match(r"^\s*(--|- )", line):
                break  # attribution
            lines.append(line.strip())
        body = " ".join(lines)
        body = re.sub(r"\s+", " ", body).strip().replace("\"", "").replace("`", "'")
        if not body:
            continue
        sents = re.split(r"(?<=[.!?])\s+", body)
        # one to three consecutive sentences make an utterance
        for i in range(len(sents)):
            for n in (1, 2, 3):
                chunk = " ".join(sents[i:i + n])
                if i + n <= len(sents) and speakable(chunk):
                    out.append(chunk)
                    break
    return out


@lru_cache(maxsize=1)
def fortune_sentences() -> tuple[str, ...]:
    """All speakable sentences from the fortunes collections, deduplicated, in a fixed order."""
    missing = [n for n in FORTUNE_FILES if not (FORTUNE_DIR / n).is_file()]
    if len(missing) == len(FORTUNE_FILES):
        raise FileNotFoundError(f"no fortunes under {FORTUNE_DIR}: install the Debian package 'fortunes'")
    seen, out = set(), []
    for name in FORTUNE_FILES:
        if name in missing:
            continue
        for s in _fortune_sentences(FORTUNE_DIR / name):
            key = " ".join(tokenize(s))
            if key not in seen:
                seen.add(key)
                out.append(s)
    return tuple(out)


# --- generated prompts -------------------------------------------------------------------------------------
_SUBJ = ["I", "we", "you", "they", "she", "he", "my brother", "our neighbor", "the teacher", "your friend",
         "my mother", "the doctor", "our team", "the children", "my sister", "the manager"]
_PAST = ["saw", "bought", "fixed", "lost", "found", "painted", "cooked", "visited", "opened", "cleaned", "sold",
         "finished", "watched", "forgot", "called", "moved"]
_BASE = ["see", "buy", "fix", "lose", "find", "paint", "cook", "visit", "open", "clean", "sell", "finish",
         "watch", "forget", "call", "move"]
_OBJ = ["the car", "the old house", "a new kitchen", "the garden", "the small boat", "that movie", "the letter",
        "the red door", "the window", "a birthday cake", "the piano", "the blue bicycle", "the garage",
        "the museum", "your brother", "the little dog", "the report", "the map"]
_TIME = ["yesterday", "last week", "this morning", "on Monday", "after dinner", "before the storm",
         "last summer", "tonight", "again", "in the evening", "a long time ago", "today"]
_AFF = ["Yes", "Yeah", "Sure", "Of course", "Absolutely", "Exactly", "Indeed", "Okay", "Certainly",
        "Definitely", "Yes indeed", "Right"]
_NEG = ["No", "Nope", "Not really", "Never", "Absolutely not", "No way", "Certainly not", "Of course not"]
_TEMPLATES = {
    "question": [
        "Do you really think {subj} {past} {obj} {time}?", "Did {subj} {base} {obj} {time}?",
        "Are you sure that {subj} {past} {obj}?", "Why would {subj} {base} {obj} {time}?",
        "Is it true that {subj} {past} {obj} {time}?", "Can we {base} {obj} {time}?",
        "Would you like to {base} {obj} with me {time}?", "Where did {subj} {base} {obj}?",
        "How long did it take to {base} {obj}?", "What happened to {obj} {time}?",
        "Could you help me {base} {obj}, please?", "Have you seen {obj}? I think {subj} {past} it {time}.",
    ],
    "negation": [
        "{neg}, {subj} did not {base} {obj} {time}.", "I don't think {subj} {past} {obj} {time}.",
        "That is not what {subj} {past} {time}.", "{neg}. I can't {base} {obj} {time}.",
        "{subj_cap} never {past} {obj}, not even once.", "There is nothing we can do about {obj} {time}.",
        "{neg}, no, no. It wasn't {obj}, it was something else.", "Nobody {past} {obj} {time}, I promise.",
        "{neg}, I won't {base} {obj} {time}, and neither will {subj}.",
    ],
    "affirmation": [
        "{aff}, {subj} {past} {obj} {time}.", "{aff}, I will {base} {obj} {time}.",
        "Yes, yes, I agree with you completely.", "{aff}. That is exactly what {subj} {past} {time}.",
        "That's right, {subj} {past} {obj} {time}.", "{aff}, we can {base} {obj} {time}, no problem.",
        "Yes, I remember {obj} very well.", "{aff}, it is true, {subj} {past} {obj}.",
    ],
}


def generated_prompts(n: int, seed: int = 1234) -> tuple[str, ...]:
    """n distinct template sentences, balanced over questions, negations and affirmations."""
    rng = np.random.default_rng(seed)
    kinds = list(_TEMPLATES)
    seen, out = set(), []
    attempts = 0
    while len(out) < n and attempts < 50 * n:
        attempts += 1
        kind = kinds[len(out) % len(kinds)]
        tpl = _TEMPLATES[kind][rng.integers(len(_TEMPLATES[kind]))]
        subj = _SUBJ[rng.integers(len(_SUBJ))]
        verb = rng.integers(len(_PAST))
        s = tpl.format(subj=subj, subj_cap=subj[0].upper() + subj[1:], past=_PAST[verb], base=_BASE[verb],
                       obj=_OBJ[rng.integers(len(_OBJ))], time=_TIME[rng.integers(len(_TIME))],
                       aff=_AFF[rng.integers(len(_AFF))], neg=_NEG[rng.integers(len(_NEG))])
        s = re.sub(r"\s+", " ", s).replace(" ?", "?").replace(" .", ".").replace(" ,", ",")
        s = s[0].upper() + s[1:]
        if s not in seen and speakable(s):
            seen.add(s)
            out.append(s)
    return tuple(out)


# --- semantic cues -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SentenceInfo:
    question: bool
    negation: bool
    affirmation: bool


def sentence_info(text: str) -> SentenceInfo:
    toks = tokenize(text)
    return SentenceInfo(question=text.rstrip().endswith("?"),
                        negation=any(t in NEGATE_WORDS for t in toks),
                        affirmation=any(t in AFFIRM_WORDS for t in toks) and not _is_right_adjective(text))


def _is_right_adjective(text: str) -> bool:
    toks = tokenize(text)
    return "right" in toks and not any(t in AFFIRM_WORDS - {"right"} for t in toks) and \
        not re.search(r"(^|[.!?]\s*)(that's )?right\b[,.!]", text, flags=re.IGNORECASE)


def word_cue(word: str, text: str) -> str | None:
    """'affirm', 'negate' or None for one token of text."""
    if word in NEGATE_WORDS:
        return "negate"
    if word in AFFIRM_WORDS and not (word == "right" and _is_right_adjective(text)):
        return "affirm"
    return None


# --- split -------------------------------------------------------------------------------------------------
SENTENCE_SPLITS = (("test", 0.10), ("val", 0.05), ("adapt", 0.08), ("train", 0.77))


def sentence_id(text: str) -> str:
    return hashlib.sha1(" ".join(tokenize(text)).encode()).hexdigest()[:12]


def sentence_split(text: str) -> str:
    """Split of a sentence by a hash of its words: stable across seeds and corpus sizes."""
    h = hash_fraction("split:" + " ".join(tokenize(text)))
    acc = 0.0
    for name, frac in SENTENCE_SPLITS:
        acc += frac
        if h < acc:
            return name
    return SENTENCE_SPLITS[-1][0]


@dataclass(frozen=True)
class Sentence:
    text: str
    source: str  # "fortune" | "prompt"

    @property
    def id(self) -> str:
        return sentence_id(self.text)


def sentence_pools(n_prompts: int = 900) -> dict[str, list[Sentence]]:
    """Sentences by split, each list in a fixed order."""
    pools: dict[str, list[Sentence]] = {name: [] for name, _ in SENTENCE_SPLITS}
    for s in fortune_sentences():
        pools[sentence_split(s)].append(Sentence(s, "fortune"))
    for s in generated_prompts(n_prompts):
        pools[sentence_split(s)].append(Sentence(s, "prompt"))
    return pools


if __name__ == "__main__":  # quick statistics
    pools = sentence_pools()
    for k, v in pools.items():
        print(k, len(v), sum(s.source == "prompt" for s in v))
    print(os.linesep.join(s.text for s in pools["train"][:10]))
