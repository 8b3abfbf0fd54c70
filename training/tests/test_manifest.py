from pathlib import Path

import pytest

from adamesh_train import manifest

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "models"


def test_manifest_lists_roles_sizes_and_checksums(tmp_path):
    text = manifest.build(FIXTURES, ["fixture_speech_encoder.onnx", "fixture_expression.onnx"])
    assert 'role = "speech_encoder"' in text and 'role = "expression"' in text
    # Same content as the committed fixture manifest's entries.
    committed = (FIXTURES / "manifest.toml").read_text()
    for line in text.splitlines():
        if line.startswith(("sha256", "bytes", "file")):
            assert line in committed


def test_duplicate_role_is_refused():
    with pytest.raises(SystemExit):
        manifest.build(FIXTURES, ["fixture_expression.onnx", "fixture_expression.onnx"])
