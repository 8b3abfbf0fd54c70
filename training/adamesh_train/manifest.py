"""Writes models/manifest.toml for the runtime: role, file, size, sha256. ONNX files carry their role in their
metadata; data files are given as ROLE=FILE (pose_styles, speech_clusters, profile).

    python -m adamesh_train.manifest --dir models speech_encoder.onnx expression.onnx pose_gpt_step.onnx \
        pose_vq_encoder.onnx pose_vq_decoder.onnx pose_styles=pose_styles.amdb \
        speech_clusters=speech_encoder.kmeans512.npy profile=profiles/default.profile
"""

from __future__ import annotations

from pathlib import Path

import onnx

from .common import sha256_file

ROLES = ("speech_encoder", "speech_encoder_frontend", "speech_encoder_context", "speech_encoder_stream", "expression",
         "expression_step", "pose_vq_encoder", "pose_vq_decoder", "pose_gpt")
DATA_ROLES = ("pose_styles", "speech_clusters", "profile")


def role_of(path: Path) -> str:
    m = onnx.load(str(path), load_external_data=False)
    meta = {p.key: p.value for p in m.metadata_props}
    role = meta.get("role")
    if role not in ROLES:
        raise SystemExit(f"{path}: metadata role {role!r} is not one of {ROLES}")
    return role


def build(dir: Path, files: list[str], header: str = "") -> str:
    lines = [f"# {header}" if header else "# Models the runtime loads. Made by: python -m adamesh_train.manifest",
             "format = 1", ""]
    seen: set[str] = set()
    for spec in files:
        if "=" in spec:
            role, name = spec.split("=", 1)
            if role not in DATA_ROLES:
                raise SystemExit(f"{spec}: data role {role!r} is not one of {DATA_ROLES}")
        else:
            name, role = spec, None
        p = dir / name
        if not p.is_file():
            raise SystemExit(f"{p}: no such file")
        role = role or role_of(p)
        if role in seen:
            raise SystemExit(f"role {role} given twice")
        seen.add(role)
        sha = sha256_file(p)
        lines += ["[[models]]", f'role = "{role}"', f'file = "{name}"', f"bytes = {p.stat().st_size}",
                  f'sha256 = "{sha}"', ""]
    return "\n".join(lines)


def write(dir: Path, files: list[str]) -> str:
    """build() written to `dir`/manifest.toml; returns the text."""
    text = build(dir, files)
    (dir / "manifest.toml").write_text(text)
    return text


if __name__ == "__main__":  # python -m adamesh_train.manifest = python -m adamesh_train manifest
    from .__main__ import run

    run("manifest")
