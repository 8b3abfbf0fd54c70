"""Random-weight ONNX test fixtures of the runtime's model contract (plumbing tests only).

These are NOT trained models: they exist so the Rust runtime's plumbing (loading, contract checks, streaming
windows, live vs offline equivalence) is tested with graphs of the real architectures:
- a tiny HuBERT (transformers' HubertModel: the raw-waveform conv front-end + transformer), random weights;
- a tiny expression model (stride-2 conv 50 -> 25 Hz, transformer layers, 52 sigmoid outputs, identity input).

    python -m adamesh_train.fixtures --out tests/fixtures/models --seed 0
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import torch
from torch import nn

from .arkit import ARKIT_NAMES
from .common import ort_session, sha256_file, torch_threads


def tiny_hubert_config():
    from transformers import HubertConfig  # heavy: only the fixture export loads it

    return HubertConfig(
        hidden_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=128,
        conv_dim=(32, 32, 32, 32, 32, 32, 32),
        conv_stride=(5, 2, 2, 2, 2, 2, 2),
        conv_kernel=(10, 3, 3, 3, 3, 2, 2),
        feat_extract_norm="layer",
        num_conv_pos_embeddings=16,
        num_conv_pos_embedding_groups=4,
        do_stable_layer_norm=True,
        hidden_dropout=0.0,
        attention_dropout=0.0,
        activation_dropout=0.0,
        feat_proj_dropout=0.0,
        layerdrop=0.0,
    )


class HubertWrapper(nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, input_values):
        return self.model(input_values).last_hidden_state


class SelfAttentionBlock(nn.Module):
    """Pre-norm transformer block with explicit reshapes, so the exported graph keeps the time axis dynamic."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width)
        self.ff = nn.Sequential(nn.Linear(width, 2 * width), nn.GELU(), nn.Linear(2 * width, width))

    def forward(self, x):
        b, w, h = x.shape[0], x.shape[2], self.heads
        q, k, v = self.qkv(self.norm1(x)).chunk(3, dim=-1)
        q, k, v = (t.reshape(b, -1, h, w // h).transpose(1, 2) for t in (q, k, v))
        att = torch.softmax(q @ k.transpose(-1, -2) / (w // h) ** 0.5, dim=-1)
        x = x + self.proj((att @ v).transpose(1, 2).reshape(b, -1, w))
        return x + self.ff(self.norm2(x))


class TinyExpression(nn.Module):
    """Shape-compatible stand-in of the expression adapter: features [1,T,D] (+identity [1,I]) -> [1,T/2,52]."""

    def __init__(self, dim=64, identity_dim=16, width=64):
        super().__init__()
        self.down = nn.Conv1d(dim, width, kernel_size=3, stride=2, padding=1)
        self.ident = nn.Linear(identity_dim, width)
        self.body = nn.Sequential(SelfAttentionBlock(width, 2), SelfAttentionBlock(width, 2))
        self.head = nn.Linear(width, len(ARKIT_NAMES))

    def forward(self, features, identity):
        x = self.down(features.transpose(1, 2)).transpose(1, 2)
        x = x + self.ident(identity).unsqueeze(1)
        return torch.sigmoid(self.head(self.body(x)))


def add_metadata(path: Path, meta: dict[str, str]) -> None:
    m = onnx.load(str(path))
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, str(v)
    onnx.save(m, str(path))


def export_encoder(out: Path, seed: int) -> Path:
    from transformers import HubertModel  # heavy: only the fixture export loads it

    torch.manual_seed(seed)
    model = HubertWrapper(HubertModel(tiny_hubert_config())).eval()
    path = out / "fixture_speech_encoder.onnx"
    x = torch.randn(1, 16000)
    torch.onnx.export(
        model, (x,), str(path), input_names=["input_values"], output_names=["last_hidden_state"],
        dynamic_axes={"input_values": {1: "samples"}, "last_hidden_state": {1: "frames"}},
        opset_version=17, dynamo=False,
    )
    add_metadata(path, {
        "role": "speech_encoder", "version": "fixture-random-0", "sample_rate": 16000, "frame_rate": 50,
        "feature_dim": 64, "hop": 320, "receptive_field": 400, "context": 50, "lookahead": 4,
        "description": "RANDOM WEIGHTS: test fixture for plumbing only, not a trained model",
    })
    return path


def export_expression(out: Path, seed: int) -> Path:
    torch.manual_seed(seed + 1)
    model = TinyExpression().eval()
    path = out / "fixture_expression.onnx"
    f = torch.randn(1, 40, 64)
    i = torch.randn(1, 16)
    torch.onnx.export(
        model, (f, i), str(path), input_names=["features", "identity"], output_names=["blendshapes"],
        dynamic_axes={"features": {1: "frames"}, "blendshapes": {1: "out_frames"}},
        opset_version=17, dynamo=False,
    )
    add_metadata(path, {
        "role": "expression", "version": "fixture-random-0", "frame_rate": 25, "input_rate": 50,
        "feature_dim": 64, "context": 8, "lookahead": 0, "output_names": ",".join(ARKIT_NAMES),
        "description": "RANDOM WEIGHTS: test fixture for plumbing only, not a trained model",
    })
    return path


def write_manifest(out: Path, entries: list[tuple[str, Path]]) -> None:
    lines = ["# RANDOM-WEIGHT TEST FIXTURES (plumbing tests only). Made by: python -m adamesh_train.fixtures",
             "format = 1", ""]
    for role, p in entries:
        lines += ["[[models]]", f'role = "{role}"', f'file = "{p.name}"', f"bytes = {p.stat().st_size}",
                  f'sha256 = "{sha256_file(p)}"', 'description = "random weights, test fixture"', ""]
    (out / "manifest.toml").write_text("\n".join(lines))


def make_fixtures(out: Path, seed: int = 0) -> tuple[Path, Path]:
    """Writes the encoder and expression fixtures and their manifest into `out` and checks that both run with
    the contract's shapes (50 Hz encoder frames; half as many expression frames); returns the two paths."""
    out.mkdir(parents=True, exist_ok=True)
    torch_threads(1)
    enc = export_encoder(out, seed)
    expr = export_expression(out, seed)
    write_manifest(out, [("speech_encoder", enc), ("expression", expr)])
    s = ort_session(enc)
    y = s.run(None, {"input_values": np.zeros((1, 16000), np.float32)})[0]
    if y.shape != (1, 49, 64):
        raise RuntimeError(f"{enc}: output {y.shape}, expected (1, 49, 64)")
    s = ort_session(expr)
    for t in (2, 18, 100):
        y = s.run(None, {"features": np.zeros((1, t, 64), np.float32), "identity": np.zeros((1, 16), np.float32)})[0]
        if y.shape != (1, t // 2, 52):
            raise RuntimeError(f"{expr}: output {y.shape} for {t} frames, expected (1, {t // 2}, 52)")
    return enc, expr


if __name__ == "__main__":  # python -m adamesh_train.fixtures = python -m adamesh_train fixtures
    from .__main__ import run

    run("fixtures")
