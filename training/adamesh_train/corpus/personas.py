"""Personas: who the face belongs to. A persona is an identity (static traits), an expression style and a
head-pose style. Voices are not personas: any persona can speak with any voice of its split.

- neutral personas (kind "neutral"): mild, near-neutral expression styles and the full range of pose styles;
  they make the pre-training data and the pose database (at least 200 of them in the full corpus).
- stylized personas (kind "stylized"): strong emotion offsets, articulation and asymmetry; each has a ~10 s
  adaptation clip and held-out test sentences.
- test personas (kind "test"): unseen near-neutral personas for the held-out test split.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

IDENTITY_DIM = 8
# identity dimensions, each a signed trait of the face at rest (see expression.identity_offsets)
IDENTITY_TRAITS = ("mouth_corners", "jaw_rest", "brow_height", "eye_openness", "lip_protrusion", "mouth_width",
                   "jaw_lateral", "jaw_range")

EMOTIONS = ("neutral", "happy", "sad", "angry", "surprised", "disgusted", "fearful", "contempt")
POSE_ARCHETYPES = ("calm", "lively", "nodder", "shaker", "tilter", "swayer", "stiff", "emphatic")


@dataclass(frozen=True)
class ExpressionStyle:
    emotion: str = "neutral"
    intensity: float = 0.0  # 0..1, scale of the emotion offsets
    articulation: float = 1.0  # gain of the viseme movements around rest
    speed: float = 1.0  # articulation speed: >1 sharper transitions, <1 more coarticulation blending
    asymmetry: float = 0.0  # -1..1, >0: left side of the face moves more
    smile_bias: float = 0.0  # 0..0.5 constant smile
    blink_rate: float = 17.0  # blinks per minute
    brow_gain: float = 1.0  # brow raise on pitch accents
    cheek_gain: float = 1.0  # cheek squint on pitch accents
    gaze_amp: float = 1.0  # amplitude of gaze shifts


@dataclass(frozen=True)
class PoseStyle:
    archetype: str = "calm"
    amplitude: float = 1.0  # overall gain of all motion
    tempo: float = 1.0  # speed of all motion
    idle_sway: float = 1.0  # slow drift, also in pauses
    speech_motion: float = 1.0  # motion coupled to speech loudness
    pitch_bias: float = 0.0  # static tilt, degrees
    yaw_bias: float = 0.0
    roll_bias: float = 0.0
    accent_gain: float = 1.0  # head beat on pitch accents
    nod_gain: float = 1.0  # nods on affirmations
    shake_gain: float = 1.0  # shakes on negations
    question_tilt: float = 1.0  # roll tilt towards the end of questions
    tilt_side: float = 1.0  # +1 or -1: which way questions tilt


@dataclass(frozen=True)
class Persona:
    id: str
    kind: str  # neutral | stylized | test
    identity: tuple  # IDENTITY_DIM floats
    expression: ExpressionStyle
    pose: PoseStyle

    def to_json(self) -> dict:
        return {"id": self.id, "kind": self.kind, "identity": [round(float(v), 6) for v in self.identity],
                "identity_traits": list(IDENTITY_TRAITS), "expression": _rounded(asdict(self.expression)),
                "pose": _rounded(asdict(self.pose))}

    @staticmethod
    def from_json(d: dict) -> "Persona":
        return Persona(d["id"], d["kind"], tuple(d["identity"]), ExpressionStyle(**d["expression"]),
                       PoseStyle(**d["pose"]))


def _rounded(d: dict) -> dict:
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in d.items()}


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


# archetype -> (amplitude, tempo, idle, speech, accent, nod, shake, question) centres
_ARCH = {
    "calm": (0.6, 0.75, 0.7, 0.6, 0.5, 0.6, 0.6, 0.6),
    "lively": (1.6, 1.35, 1.0, 1.5, 1.3, 1.1, 1.1, 1.0),
    "nodder": (1.0, 1.0, 0.6, 0.8, 1.2, 1.8, 0.4, 0.6),
    "shaker": (1.0, 1.05, 0.6, 0.8, 0.6, 0.4, 1.8, 0.6),
    "tilter": (0.9, 0.9, 0.8, 0.7, 0.7, 0.7, 0.7, 1.8),
    "swayer": (1.2, 0.65, 1.8, 0.6, 0.5, 0.6, 0.6, 0.8),
    "stiff": (0.3, 1.0, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3),
    "emphatic": (1.3, 1.15, 0.6, 1.2, 1.9, 1.0, 1.0, 0.8),
}


def sample_pose_style(rng: np.random.Generator, archetype: str | None = None) -> PoseStyle:
    arch = archetype or POSE_ARCHETYPES[rng.integers(len(POSE_ARCHETYPES))]
    c = _ARCH[arch]
    j = lambda v, s=0.2: float(max(0.0, v * np.exp(rng.normal(0, s))))  # noqa: E731
    tilt = 6.0 if arch == "tilter" else 3.0
    return PoseStyle(archetype=arch, amplitude=j(c[0]), tempo=float(np.clip(j(c[1], 0.12), 0.5, 1.8)),
                     idle_sway=j(c[2]), speech_motion=j(c[3]), pitch_bias=float(rng.normal(0, 2.5)),
                     yaw_bias=float(rng.normal(0, 2.5)), roll_bias=float(rng.normal(0, tilt)),
                     accent_gain=j(c[4]), nod_gain=j(c[5]), shake_gain=j(c[6]), question_tilt=j(c[7]),
                     tilt_side=float(1.0 if rng.random() < 0.5 else -1.0))


def sample_expression_style(rng: np.random.Generator, stylized: bool, emotion: str | None = None
                            ) -> ExpressionStyle:
    if stylized:
        emo = emotion or EMOTIONS[1 + rng.integers(len(EMOTIONS) - 1)]
        return ExpressionStyle(
            emotion=emo, intensity=_u(rng, 0.55, 1.0), articulation=_u(rng, 0.6, 1.5), speed=_u(rng, 0.7, 1.4),
            asymmetry=_u(rng, -0.6, 0.6), smile_bias=_u(rng, 0.1, 0.35) if emo in ("happy", "contempt") else
            _u(rng, 0.0, 0.08), blink_rate=_u(rng, 8, 30), brow_gain=_u(rng, 0.4, 2.0),
            cheek_gain=_u(rng, 0.4, 2.0), gaze_amp=_u(rng, 0.5, 1.6))
    emo = emotion or EMOTIONS[rng.integers(len(EMOTIONS))]
    return ExpressionStyle(
        emotion=emo, intensity=_u(rng, 0.0, 0.25) if emo != "neutral" else 0.0,
        articulation=_u(rng, 0.85, 1.15), speed=_u(rng, 0.9, 1.1), asymmetry=_u(rng, -0.15, 0.15),
        smile_bias=_u(rng, 0.0, 0.08), blink_rate=_u(rng, 12, 24), brow_gain=_u(rng, 0.7, 1.3),
        cheek_gain=_u(rng, 0.7, 1.3), gaze_amp=_u(rng, 0.7, 1.3))


def make_personas(kind: str, n: int, seed: int) -> list[Persona]:
    """n personas of one kind, each drawn from its own seeded stream (so a persona does not change when n
    changes). Pose archetypes and emotions cycle so that every one appears."""
    prefix = {"neutral": "pn", "stylized": "ps", "test": "pt"}[kind]
    out = []
    for i in range(n):
        rng = np.random.default_rng([seed, {"neutral": 1, "stylized": 2, "test": 3}[kind], i])
        arch = POSE_ARCHETYPES[i % len(POSE_ARCHETYPES)]
        emotion = EMOTIONS[1 + i % (len(EMOTIONS) - 1)] if kind == "stylized" else None
        identity = tuple(float(v) for v in np.clip(rng.normal(0, 1, IDENTITY_DIM), -2.5, 2.5))
        out.append(Persona(f"{prefix}{i:03d}", kind, identity,
                           sample_expression_style(rng, kind == "stylized", emotion),
                           sample_pose_style(rng, arch)))
    return out
