"""The corpus' one phone set (ARPAbet without stress, plus SIL) and the maps from every TTS backend's symbols.

Every voice reports its phones in its own alphabet (mbrola SAMPA, espeak-ng mnemonics, the CMU "radio" set of
flite/festival, festival's British MRPA set, pocketsphinx ARPAbet). `to_arpabet` maps one symbol to zero, one or two
corpus phones; `normalize_segments` applies it to a whole timed sequence, splitting two-phone symbols (r-coloured
diphthongs, syllabic l) in time and merging zero-phone symbols into their left neighbour.
"""
from __future__ import annotations

from dataclasses import dataclass

SIL = "SIL"
VOWELS = ("AA", "AE", "AH", "AO", "AW", "AY", "EH", "ER", "EY", "IH", "IY", "OW", "OY", "UH", "UW")
CONSONANTS = ("B", "CH", "D", "DH", "F", "G", "HH", "JH", "K", "L", "M", "N", "NG", "P", "R", "S", "SH", "T",
              "TH", "V", "W", "Y", "Z", "ZH")
PHONES = (SIL,) + VOWELS + CONSONANTS
PHONE_INDEX = {p: i for i, p in enumerate(PHONES)}
BILABIALS = frozenset(("P", "B", "M"))
FUNCTION_WORDS = frozenset("""a an the of to in on at by for from with and or but if so as is am are was were be been
it its it's i me my we our you your he him his she her they them their this that these those do does did have has had
will would can could shall should may might must not no than then there here what who whom which when where why how
just also very too up out off over into onto about""".split())


class PhoneMapError(ValueError):
    """A backend produced a phone symbol the corpus does not know."""


_CONS = {c.lower(): c for c in CONSONANTS}

# espeak-ng mnemonics (formant voices through the library). Two-phone entries are r-coloured vowels; for a
# non-rhotic accent only the vowel is kept.
ESPEAK = {
    "_": SIL, "_:": SIL, "_!": SIL, "_|": SIL, "_^_": SIL,
    "I": "IH", "I#": "IH", "I2": "IH", "i": "IY", "i:": "IY", "E": "EH", "a": "AE", "aa": "AE", "a#": "AH",
    "@": "AH", "@2": "AH", "@5": "AH", "@-": "AH", "V": "AH", "3": "ER", "3:": "ER", "VR": "ER", "IR": "ER",
    "u:": "UW", "U": "UH", "0": "AA", "O:": "AO", "O": "AO", "O2": "AO", "A:": "AA", "oU": "OW", "@U": "OW",
    "eI": "EY", "aI": "AY", "aI2": "AY", "aI3": "AY", "aU": "AW", "OI": "OY",
    "O@": ("AO", "R"), "A@": ("AA", "R"), "e@": ("EH", "R"), "i@3": ("IH", "R"), "i@": ("IH", "R"),
    "U@": ("UH", "R"), "o@": ("AO", "R"), "aI@": ("AY", "ER"), "aU@": ("AW", "ER"), "@L": ("AH", "L"),
    "n-": "N", "r-": "R", "w#": "W", "t#": "T", "t2": "T", "t[": "T", "d#": "D", "z#": "Z", "l/": "L", "l#": "L",
    "?": "T", ";": (), "T": "TH", "D": "DH", "S": "SH", "Z": "ZH", "tS": "CH", "dZ": "JH", "N": "NG",
    "j": "Y", "h": "HH", "x": "HH",
}
# mbrola us1/us2/us3 SAMPA as espeak-ng --pho writes it
MBROLA_US = {
    "_": SIL, "@": "AH", "r=": "ER", "I": "IH", "i": "IY", "E": "EH", "{": "AE", "V": "AH", "u": "UW", "U": "UH",
    "A": "AA", "O": "AO", "O2": "AO", "EI": "EY", "AI": "AY", "@U": "OW", "aU": "AW", "OI": "OY",
    "t_h": "T", "p_h": "P", "k_h": "K", "4": "T", "l=": ("AH", "L"), "n=": "N", "m=": "M", "n-": "N",
    "D": "DH", "T": "TH", "S": "SH", "Z": "ZH",
    "tS": "CH", "dZ": "JH", "N": "NG", "j": "Y", "h": "HH",
}
# mbrola en1 (British) SAMPA
MBROLA_EN1 = {
    "_": SIL, "I": "IH", "@": "AH", "u:": "UW", "e": "EH", "5": "L", "{": "AE", "O:": "AO", "Q": "AA", "eI": "EY",
    "V": "AH", "i:": "IY", "aI": "AY", "@U": "OW", "A:": "AA", "3:": "ER", "U": "UH", "aU": "AW", "I@": "IH",
    "e@": "EH", "OI": "OY", "U@": "UH", "n-": "N", "m-": "M", "l-": "L", "D": "DH", "T": "TH", "S": "SH",
    "Z": "ZH", "tS": "CH", "dZ": "JH",
    "N": "NG", "j": "Y", "h": "HH",
}
# CMU "radio" phone set: flite voices, festival kal/ked/slt
RADIO = {"pau": SIL, "h#": SIL, "brth": SIL, "ax": "AH", "axr": "ER", "dx": "T", "hv": "HH", "ix": "IH",
         "el": ("AH", "L"), "em": "M", "en": "N", "nx": "N"}
RADIO.update({v.lower(): v for v in VOWELS})
# festival rab_diphone (MRPA, British)
MRPA = {
    "#": SIL, "@": "AH", "uu": "UW", "ii": "IY", "e": "EH", "y": "Y", "ei": "EY", "a": "AE", "oo": "AO",
    "ou": "OW", "ai": "AY", "uh": "AH", "o": "AA", "aa": "AA", "h": "HH", "u": "UH", "@@": "ER", "e@": "EH",
    "i@": "IH", "u@": "UH", "oi": "OY", "au": "AW", "i": "IH",
}
# pocketsphinx (cmudict ARPAbet, upper case)
SPHINX = {"SIL": SIL, "+SPN+": SIL, "+NSN+": SIL, "<sil>": SIL}
SPHINX.update({p: p for p in PHONES})

TABLES = {"espeak": ESPEAK, "mbrola_us": MBROLA_US, "mbrola_en1": MBROLA_EN1, "radio": RADIO, "mrpa": MRPA,
          "sphinx": SPHINX}


def to_arpabet(symbol: str, table: str, rhotic: bool = True) -> tuple[str, ...]:
    """Maps one backend symbol to 0, 1 or 2 corpus phones. Raises PhoneMapError for an unknown symbol."""
    mapping = TABLES[table]
    out = mapping.get(symbol)
    if out is None and table != "sphinx":
        out = _CONS.get(symbol)
        if out is None and symbol.lower() in _CONS and table in ("radio", "mrpa"):
            out = _CONS[symbol.lower()]
    if out is None:
        raise PhoneMapError(f"unknown phone symbol {symbol!r} in the {table} phone set")
    if isinstance(out, str):
        return (out,)
    if len(out) == 2 and not rhotic and out[1] in ("R", "ER"):
        return (out[0],) if out[1] == "R" else (out[0], "AH")
    return tuple(out)


@dataclass(frozen=True)
class Segment:
    """A labelled interval in samples, [start, end)."""
    label: str
    start: int
    end: int


def normalize_segments(raw: list[tuple[str, int, int]], table: str, rhotic: bool = True) -> list[Segment]:
    """Maps raw (symbol, start, end) segments to corpus phones: splits two-phone symbols 60/40, merges symbols
    that map to nothing into the previous phone, merges adjacent pauses and drops empty intervals."""
    out: list[Segment] = []
    for sym, start, end in raw:
        if end <= start:
            continue
        labels = to_arpabet(sym, table, rhotic)
        if not labels:
            if out:
                prev = out[-1]
                out[-1] = Segment(prev.label, prev.start, end)
            else:
                out.append(Segment(SIL, start, end))
            continue
        if len(labels) == 1:
            pieces = [(labels[0], start, end)]
        else:
            mid = start + int(round(0.6 * (end - start)))
            pieces = [(labels[0], start, mid), (labels[1], mid, end)]
        for lab, s, e in pieces:
            if e <= s:
                continue
            if out and lab == SIL and out[-1].label == SIL:
                out[-1] = Segment(SIL, out[-1].start, e)
            else:
                out.append(Segment(lab, s, e))
    return out


def check_contiguous(segs: list[Segment], n_samples: int) -> None:
    """Raises ValueError unless segs tile [0, n_samples) exactly."""
    if not segs:
        raise ValueError("no phone segments")
    if segs[0].start != 0 or segs[-1].end != n_samples:
        raise ValueError(f"segments cover [{segs[0].start}, {segs[-1].end}) not [0, {n_samples})")
    for a, b in zip(segs, segs[1:]):
        if a.end != b.start:
            raise ValueError(f"gap or overlap between {a} and {b}")
        if b.end <= b.start:
            raise ValueError(f"empty segment {b}")
