"""Corpus sizes, voice and persona splits, and the list of utterances to make (the plan).

Splits (manifest field `split`):
- train: neutral personas x train voices x train sentences (expression pre-training, encoder, pose VQ-VAE and
  Pose GPT, pose style database).
- val: the same personas and voices on val sentences (model selection).
- adapt: each stylized persona's ~10 s reference clip (adaptation data, pose style retrieval reference).
- adapt_test: the stylized personas on held-out test sentences (evaluation after adaptation).
- test: unseen test personas x held-out voices x test sentences (generalization).
- real: the recorded Allison prompts, pocketsphinx-aligned (encoder data), driven by train personas.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..common import hash_fraction, hash_int
from .allison import SKIP_DIRS
from .personas import Persona, make_personas
from .text import Sentence, sentence_pools, tokenize
from .tts import Voice, voice_catalogue

ALLISON_DIR = Path("/usr/share/asterisk/sounds/en_US_f_Allison")
HELDOUT_SPEAKERS = frozenset({"us3", "rms"})
ESPEAK_HELDOUT_FRACTION = 0.2
ADAPT_SECONDS = 10.0


@dataclass(frozen=True)
class Size:
    neutral: int
    stylized: int
    test: int
    train_per_persona: int
    val: int
    adapt_test_per_persona: int
    test_per_persona: int
    real: int | None  # None = all Allison prompts
    adapt_seconds: float = ADAPT_SECONDS
    max_words: int = 32


SIZES = {
    "tiny": Size(neutral=3, stylized=1, test=1, train_per_persona=2, val=1, adapt_test_per_persona=1,
                 test_per_persona=2, real=2, adapt_seconds=4.0, max_words=9),
    "small": Size(neutral=24, stylized=4, test=4, train_per_persona=4, val=12, adapt_test_per_persona=4,
                  test_per_persona=4, real=40),
    "full": Size(neutral=240, stylized=32, test=24, train_per_persona=10, val=240, adapt_test_per_persona=8,
                 test_per_persona=6, real=None),
}


@dataclass
class UttSpec:
    id: str
    split: str
    persona: str
    voice: str
    text: str = ""
    source: str = "fortune"  # fortune | prompt | allison | custom
    sentence_id: str = ""
    tempo: float = 1.0
    pitch: float = 1.0
    rms_db: float = -20.0
    pad_lead: float = 0.3
    pad_tail: float = 0.3
    seed: int = 0
    wav_in: str = ""  # real speech: the recording

    def to_json(self) -> dict:
        return asdict(self)


def utt_seed(seed: int, utt_id: str) -> int:
    return hash_int(f"{seed}/{utt_id}", 15)


def voice_split(v: Voice) -> str:
    """'test' for held-out voices (two recorded speakers and a fifth of the espeak-ng voices), else 'train'."""
    if v.speaker in HELDOUT_SPEAKERS:
        return "test"
    if v.backend == "espeak" and hash_fraction("heldout:" + v.id) < ESPEAK_HELDOUT_FRACTION:
        return "test"
    return "train"


def voice_pools(only: set[str] | None = None) -> dict[str, list[tuple[Voice, float]]]:
    """Voices with sampling weights per voice split: every recorded voice weight 1, all espeak voices of a split
    together weight 4."""
    pools: dict[str, list[tuple[Voice, float]]] = {"train": [], "test": []}
    for v in voice_catalogue():
        if only is not None and v.id not in only:
            continue
        pools[voice_split(v)].append((v, 1.0))
    for k, lst in pools.items():
        n_es = sum(1 for v, _ in lst if v.backend == "espeak")
        pools[k] = [(v, (4.0 / n_es if v.backend == "espeak" else 1.0)) for v, _ in lst]
    return pools


@dataclass
class Plan:
    size: str
    seed: int
    personas: list[Persona]
    utterances: list[UttSpec]
    notes: list[str] = field(default_factory=list)


class _Picker:
    """Draws sentences from one pool without replacement (reshuffled when used up), prompts ~30 % of the time."""

    def __init__(self, sentences: list[Sentence], rng: np.random.Generator, max_words: int):
        ok = [s for s in sentences if len(tokenize(s.text)) <= max_words]
        self.fortunes = [s for s in ok if s.source == "fortune"]
        self.prompts = [s for s in ok if s.source == "prompt"]
        self.rng = rng
        self.queues = {"fortune": [], "prompt": []}

    def next(self) -> Sentence:
        kind = "prompt" if (self.rng.random() < 0.3 and self.prompts) or not self.fortunes else "fortune"
        q = self.queues[kind]
        if not q:
            src = self.prompts if kind == "prompt" else self.fortunes
            q.extend(src[i] for i in self.rng.permutation(len(src)))
        return q.pop()


def _est_seconds(text: str, tempo: float) -> float:
    return 0.34 * len(tokenize(text)) / tempo + 0.9


def make_plan(size: str, seed: int, only_voices: set[str] | None = None, real: bool = True) -> Plan:
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r} (choose from {', '.join(SIZES)})")
    cfg = SIZES[size]
    rng = np.random.default_rng([seed, 77])
    neutral = make_personas("neutral", cfg.neutral, seed)
    stylized = make_personas("stylized", cfg.stylized, seed)
    test_p = make_personas("test", cfg.test, seed)
    pools = sentence_pools()
    pickers = {k: _Picker(v, np.random.default_rng([seed, i, 5]), cfg.max_words)
               for i, (k, v) in enumerate(sorted(pools.items()))}
    vpools = voice_pools(only_voices)
    notes = []
    for k in ("train", "test"):
        if not vpools[k]:
            notes.append(f"no {k} voices selected: the {k} voice pool falls back to the other pool")
    if not vpools["train"]:
        vpools["train"] = vpools["test"]
    if not vpools["test"]:
        vpools["test"] = vpools["train"]
    if not vpools["train"]:
        raise ValueError("no voices selected")

    # tiny: walk through the backends so that every one of them is exercised
    cyc = {k: _backend_cycle(v) for k, v in vpools.items()}
    counters = {"train": 0, "test": 0}

    def pick_voice(vsplit: str) -> Voice:
        if size == "tiny":
            lst = cyc[vsplit]
            v = lst[counters[vsplit] % len(lst)]
            counters[vsplit] += 1
            return v
        vs, w = zip(*vpools[vsplit])
        w = np.array(w) / np.sum(w)
        return vs[rng.choice(len(vs), p=w)]

    utts: list[UttSpec] = []

    def add(split: str, persona: Persona, k: int, sent: Sentence, vsplit: str):
        v = pick_voice(vsplit)
        uid = f"{split}-{persona.id}-{k:03d}"
        r = np.random.default_rng(utt_seed(seed, uid))
        utts.append(UttSpec(id=uid, split=split, persona=persona.id, voice=v.id, text=sent.text,
                            source=sent.source, sentence_id=sent.id, tempo=round(float(r.uniform(0.88, 1.15)), 4),
                            pitch=round(float(r.uniform(0.9, 1.1)), 4), rms_db=round(float(r.uniform(-26, -16)), 2),
                            pad_lead=round(float(r.uniform(0.15, 0.45)), 3),
                            pad_tail=round(float(r.uniform(0.2, 0.5)), 3), seed=utt_seed(seed, uid)))

    for p in neutral:
        for k in range(cfg.train_per_persona):
            add("train", p, k, pickers["train"].next(), "train")
    for j in range(cfg.val):
        p = neutral[j % len(neutral)]
        add("val", p, j // len(neutral), pickers["val"].next(), "train")
    for p in stylized:
        total, k = 0.0, 0
        while total < cfg.adapt_seconds:
            s = pickers["adapt"].next()
            add("adapt", p, k, s, "train")
            total += _est_seconds(s.text, utts[-1].tempo)
            k += 1
        for k in range(cfg.adapt_test_per_persona):
            add("adapt_test", p, k, pickers["test"].next(), "train")
    for p in test_p:
        for k in range(cfg.test_per_persona):
            add("test", p, k, pickers["test"].next(), "test")
    if real:
        utts.extend(_real_specs(cfg, seed, neutral, notes))
    return Plan(size, seed, neutral + stylized + test_p, utts, notes)


def _backend_cycle(pool: list[tuple[Voice, float]]) -> list[Voice]:
    """One voice per backend first, then the rest, in catalogue order."""
    first, rest, seen = [], [], set()
    for v, _ in pool:
        (rest if v.backend in seen else first).append(v)
        seen.add(v.backend)
    return first + rest


def allison_files() -> list[Path]:
    if not ALLISON_DIR.is_dir():
        return []
    return sorted(p for p in ALLISON_DIR.rglob("*.wav")
                  if p.is_file() and p.relative_to(ALLISON_DIR).parts[0] not in SKIP_DIRS)


def _real_specs(cfg: Size, seed: int, personas: list[Persona], notes: list[str]) -> list[UttSpec]:
    files = allison_files()
    if not files:
        notes.append(f"no Allison prompts under {ALLISON_DIR} (Debian package asterisk-core-sounds-en-wav)")
        return []
    if cfg.real is not None:
        # a spread over the whole collection, not just the first folder
        idx = np.linspace(0, len(files) - 1, cfg.real).round().astype(int)
        files = [files[i] for i in sorted(set(idx))]
    out = []
    for i, f in enumerate(files):
        rel = f.relative_to(ALLISON_DIR).with_suffix("")
        uid = "real-allison-" + "_".join(rel.parts)
        p = personas[i % len(personas)]
        out.append(UttSpec(id=uid, split="real", persona=p.id, voice="allison", source="allison",
                           wav_in=str(f), seed=utt_seed(seed, uid), rms_db=-20.0, pad_lead=0.0, pad_tail=0.0))
    return out
