"""Tests of the avatar asset (assets/avatar/head.amav): reader, writer round trip, blendshapes, regions."""

from pathlib import Path

import numpy as np
import pytest

from adamesh_train import avatar
from adamesh_train.arkit import ARKIT_NAMES, INDEX

ASSET = Path(__file__).resolve().parents[2] / "assets" / "avatar" / "head.amav"


@pytest.fixture(scope="module")
def av():
    return avatar.load_avatar(ASSET)


def test_header_and_names(av):
    assert av.shape_names == ARKIT_NAMES
    assert 3000 < av.vertex_count < 20000
    assert [p[0] for p in av.parts] == list(avatar.PARTS)
    assert ASSET.stat().st_size < 4 * 1024 * 1024
    # Triangles sorted by part, ranges contiguous.
    end = 0
    for _, first, count in av.parts:
        assert count == 0 or first == end
        end += count
    assert end == len(av.triangles)
    n = np.linalg.norm(av.normals, axis=1)
    assert np.allclose(n, 1.0, atol=1e-3)


def test_round_trip(av, tmp_path):
    out = tmp_path / "copy.amav"
    size = avatar.save_avatar(out, av)
    assert size == out.stat().st_size == ASSET.stat().st_size
    assert out.read_bytes() == ASSET.read_bytes()
    back = avatar.load_avatar(out)
    assert np.array_equal(back.positions, av.positions)
    assert np.array_equal(back.delta_value, av.delta_value)
    assert back.regions.keys() == av.regions.keys()


def test_corrupt_files_are_rejected(tmp_path):
    data = ASSET.read_bytes()
    bad = tmp_path / "bad.amav"
    bad.write_bytes(b"NOPE" + data[4:])
    with pytest.raises(avatar.AvatarFormatError):
        avatar.load_avatar(bad)
    bad.write_bytes(data[:-8])
    with pytest.raises(avatar.AvatarFormatError):
        avatar.load_avatar(bad)


def test_neutral_is_zero_weights(av):
    assert np.array_equal(av.apply(np.zeros(52)), av.positions)
    with pytest.raises(ValueError):
        av.apply(np.zeros(51))


def test_head_size_is_plausible_mm(av):
    skin = av.part_vertices("skin")
    ext = av.positions[skin].max(0) - av.positions[skin].min(0)
    assert 130 < ext[0] < 220  # head width with ears
    assert 200 < ext[1] < 330  # neck bottom to crown


def test_jaw_open_moves_lower_lip_down(av):
    lips = av.regions["lips"]
    centre_y = np.median(av.positions[lips, 1])
    lower = lips[av.positions[lips, 1] < centre_y - 2.0]
    upper = lips[av.positions[lips, 1] > centre_y + 2.0]
    assert len(lower) > 20 and len(upper) > 20
    w = np.zeros(52)
    w[INDEX["jawOpen"]] = 1.0
    d = av.apply(w) - av.positions
    assert -45.0 < d[lower, 1].mean() < -8.0  # mm
    assert d[lower, 1].mean() < d[upper, 1].mean() - 5.0
    half = av.apply(w * 0.5) - av.positions
    assert np.allclose(half, d * 0.5, atol=1e-4)


def test_blink_closes_upper_lid(av):
    w = np.zeros(52)
    w[INDEX["eyeBlinkLeft"]] = 1.0
    d = av.apply(w) - av.positions
    left = av.regions["eye_left"]
    assert d[left, 1].min() < -5.0
    assert np.abs(d[av.regions["eye_right"]]).max() < 0.5


def test_regions_non_empty_and_valid(av):
    for name in ("lips", "eyes", "eye_left", "eye_right"):
        idx = av.regions[name]
        assert len(idx) > 50, name
        assert idx.max() < av.vertex_count
        assert np.all(av.vertex_part[idx] == avatar.PART["skin"])
    # Lips sit below the eyes and the left eye is on +x.
    assert av.positions[av.regions["lips"], 1].mean() < av.positions[av.regions["eyes"], 1].mean() - 40
    assert av.positions[av.regions["eye_left"], 0].mean() > 0 > av.positions[av.regions["eye_right"], 0].mean()


def test_every_shape_has_deltas(av):
    for s, name in enumerate(ARKIT_NAMES):
        idx, d = av.shape_deltas(s)
        assert len(idx) > 0, name
        assert np.all(np.diff(idx.astype(np.int64)) > 0), name


def test_lip_and_eye_vertex_errors(av):
    gt = np.zeros((4, 52))
    pred = gt.copy()
    assert av.lip_vertex_error(pred, gt) == 0.0
    pred[:, INDEX["jawOpen"]] = 1.0
    lve = av.lip_vertex_error(pred, gt)
    # Equals the brute-force maximum over the lip vertices of the full meshes.
    d = np.linalg.norm(av.apply(pred[0]) - av.apply(gt[0]), axis=1)[av.regions["lips"]].max()
    assert abs(lve - d) < 1e-3 and 8.0 < lve < 50.0
    blink = np.zeros((2, 52))
    blink[:, INDEX["eyeBlinkLeft"]] = 1.0
    assert av.eye_vertex_error(blink, np.zeros((2, 52))) > 5.0
    assert av.eye_vertex_error(pred, gt) < av.lip_vertex_error(pred, gt)
