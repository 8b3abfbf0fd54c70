"""The expression step graph (expression/step.py): one output frame per call with caches == the runtime's windows of
the window graph, from the stream start on, for the base weights and for a profile's merged weights (copied into
the step graph by initializer name). Random-weight fixture models; fast."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from adamesh_train.common import ort_session
from adamesh_train.expression import molora
from adamesh_train.expression.export import export_onnx, streaming_windows
from adamesh_train.expression.model import ExpressionAdapter, ExpressionConfig
from adamesh_train.expression.step import (ROLE, check_step, export_step, parent_names, run_steps,
                                           with_parent_weights, zero_cache)

torch.set_num_threads(1)
TINY = dict(feature_dim=16, width=32, heads=2, audio_layers=1, decoder_layers=2, style_layers=1, band=3,
            identity_dim=8, style_dim=8, dropout=0.0)


def fixture_model(seed=0, **kw) -> ExpressionAdapter:
    """A random-weight fixture model (not trained): every tensor random, so that no two are equal (the exporter
    would merge equal initializers, as it does the gains of an untrained model's LayerNorms)."""
    torch.manual_seed(seed)
    m = ExpressionAdapter(ExpressionConfig(**{**TINY, **kw})).eval()
    with torch.no_grad():
        for n, t in list(m.named_parameters()) + list(m.named_buffers()):
            if n.endswith("norm.weight") or n.endswith("norm2.weight"):
                t.uniform_(0.5, 1.5)
            elif t.dim() == 1 or n.endswith(".rel"):
                t.normal_(0, 0.3)
    return m


def _inputs(m, frames, seed=1):
    rng = np.random.default_rng(seed)
    f = rng.standard_normal((1, 2 * frames, m.cfg.feature_dim)).astype(np.float32)
    i = (0.5 * rng.standard_normal((1, m.cfg.identity_dim))).astype(np.float32)
    s = (0.5 * rng.standard_normal((1, m.cfg.style_dim))).astype(np.float32)
    return f, i, s


@pytest.mark.parametrize("kw", [{}, {"band": 4}, {"band": 6, "conv_kernel": 3}])
def test_step_graph_equals_runtime_windows_from_the_start(tmp_path, kw):
    m = fixture_model(**kw)
    parent, step = tmp_path / "e.onnx", tmp_path / "e.step.onnx"
    export_onnx(m, parent, "t-1")
    meta = export_step(m, step, parent)
    sess = ort_session(step)
    md = sess.get_modelmeta().custom_metadata_map
    assert md["role"] == ROLE and md["parent_role"] == "expression" and md["version"] == "t-1"
    assert md["parent_sha256"] == hashlib.sha256(parent.read_bytes()).hexdigest() == meta["parent_sha256"]
    c = zero_cache(sess)
    layers, frames = len(m.audio) + len(m.decoder), max(m.cfg.band, m.cfg.conv_kernel - 1)
    assert c["cache"].shape == (layers, 3, frames, m.cfg.width) and c["cache_valid"].shape == (1, frames)
    ins = {x.name: x.shape for x in sess.get_inputs()}
    assert ins["features"] == [1, 2, 16] and ins["cache"] == list(c["cache"].shape)
    # every weight of the step graph is one of the parent's initializers (same name, same values)
    shared = set(md["parent_initializers"].split(","))
    import onnx
    pinit = {t.name for t in onnx.load(str(parent)).graph.initializer}
    sinit = {t.name: t for t in onnx.load(str(step)).graph.initializer}
    assert shared <= pinit and shared <= set(sinit) and len(shared) >= 10 * layers
    f, i, s = _inputs(m, 3 * m.cfg.receptive_field())
    y = run_steps(sess, f, i, s)
    w = streaming_windows(ort_session(parent), f, i, s, int(md["context"]), step=1)
    assert y.shape == w.shape
    assert np.abs(y - w).max() < 1e-5, "steady state and start"
    assert np.abs(y[:5] - w[:5]).max() < 1e-5, "stream start (window shorter than the context)"
    chk = check_step(step, parent, frames=40)
    assert chk["step_vs_window"] < 1e-5 and chk["step_vs_window_start"] < 1e-5


def test_step_graph_is_deterministic_and_refuses_a_foreign_parent(tmp_path):
    m = fixture_model()
    parent = tmp_path / "e.onnx"
    export_onnx(m, parent, "t-1")
    export_step(m, tmp_path / "a.onnx", parent)
    export_step(m, tmp_path / "b.onnx", parent)
    assert (tmp_path / "a.onnx").read_bytes() == (tmp_path / "b.onnx").read_bytes()
    other = tmp_path / "other.onnx"
    export_onnx(fixture_model(seed=5), other, "t-1")
    with pytest.raises(ValueError, match="not an export"):
        export_step(m, tmp_path / "c.onnx", other)
    untrained = ExpressionAdapter(ExpressionConfig(**TINY)).eval()  # equal LayerNorm gains
    export_onnx(untrained, tmp_path / "u.onnx", "t-1")
    with pytest.raises(ValueError, match="equal weight tensors"):
        export_step(untrained, tmp_path / "u.step.onnx", tmp_path / "u.onnx")
    assert len(parent_names(m)) == len(set(parent_names(m).values()))


@pytest.mark.parametrize("mode", ["molora", "full"])
def test_profile_weights_run_in_the_base_step_graph(tmp_path, mode):
    """A profile's merged window model's weights, copied into the base step graph by name, give the profile's
    windows; the base step graph alone does not (the test can fail)."""
    base = fixture_model()
    parent, step = tmp_path / "e.onnx", tmp_path / "e.step.onnx"
    export_onnx(base, parent, "t-1")
    export_step(base, step, parent)
    adapted = fixture_model()
    molora.setup_adaptation(adapted, mode)
    with torch.no_grad():
        for p in adapted.parameters():
            if p.requires_grad:
                p.add_(0.05 * torch.randn_like(p))
    molora.merge_all(adapted)
    adapted.eval()
    merged = tmp_path / "me.onnx"
    export_onnx(adapted, merged, "t-1")
    sess = ort_session(with_parent_weights(step.read_bytes(), merged.read_bytes()))
    f, i, s = _inputs(base, 50, seed=3)
    w = streaming_windows(ort_session(merged), f, i, s, base.cfg.receptive_field(), step=1)
    assert np.abs(run_steps(sess, f, i, s) - w).max() < 1e-5
    assert np.abs(run_steps(ort_session(step), f, i, s) - w).max() > 1e-3
    # a parent without the step graph's initializers is refused
    tiny = tmp_path / "tiny.onnx"
    export_onnx(fixture_model(width=16, heads=2), tiny, "t-1")
    with pytest.raises(ValueError, match="no initializer"):
        with_parent_weights(step.read_bytes(), tiny.read_bytes())
