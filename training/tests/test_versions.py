"""The versions the export / build commands default to (adamesh_train/versions.py) are those of the shipped files
in models/ (their metadata `version`), so a rebuild without --version names what it replaces."""
from __future__ import annotations

import tomllib
from pathlib import Path

import onnx
import pytest

from adamesh_train import versions as V
from adamesh_train.encoder.__main__ import parser as encoder_parser
from adamesh_train.expression.__main__ import parser as expression_parser
from adamesh_train.pose.__main__ import parser as pose_parser
from adamesh_train.pose.style import read_db

MODELS = Path(__file__).resolve().parents[2] / "models"


def _onnx_version(name: str) -> str:
    m = onnx.load(str(MODELS / name), load_external_data=False)
    return {p.key: p.value for p in m.metadata_props}["version"]


@pytest.mark.parametrize("name,version", [
    ("speech_encoder.onnx", V.SPEECH_ENCODER_VERSION), ("expression.onnx", V.EXPRESSION_VERSION),
    ("pose_vq_encoder.onnx", V.POSE_VQ_VERSION), ("pose_vq_decoder.onnx", V.POSE_VQ_VERSION),
    ("pose_gpt_step.onnx", V.POSE_GPT_VERSION)])
def test_shipped_onnx_versions(name, version):
    assert _onnx_version(name) == version


def test_shipped_style_database_version():
    manifest = tomllib.loads((MODELS / "manifest.toml").read_text())
    (entry,) = [m for m in manifest["models"] if m["role"] == "pose_styles"]
    _, meta = read_db(MODELS / entry["file"])
    assert meta["version"] == V.POSE_STYLES_VERSION


def test_cli_defaults_name_the_shipped_versions():
    p = pose_parser()
    export = p.parse_args(["export"])
    assert (export.version, export.vq_version) == (V.POSE_GPT_VERSION, V.POSE_VQ_VERSION)
    assert p.parse_args(["build-db"]).version == V.POSE_STYLES_VERSION
    assert p.parse_args(["upgrade-db"]).version == V.POSE_STYLES_VERSION
    assert encoder_parser().parse_args(["export", "--corpus", "c"]).version == V.SPEECH_ENCODER_VERSION
    assert expression_parser().parse_args(["export", "--model", "m.pt"]).version == V.EXPRESSION_VERSION
