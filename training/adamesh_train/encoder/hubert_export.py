"""Export a real (pre-trained) HuBERT to the runtime's speech-encoder contract.

    python -m adamesh_train.encoder export-hubert --model facebook/hubert-base-ls960 --out models/hubert_base.onnx
    python -m adamesh_train.encoder export-hubert --model /path/to/local/checkpoint_dir --out models/hubert.onnx

`--model` is a Hugging Face hub id (needs the hub or its local cache; nothing can be downloaded on the build
machines) or a local directory with config.json + weights. `--random-init` builds the model from the config only
(random weights), which is how the tests exercise this path. The graph is the full HubertModel (no band mask): its
position conv (kernel 128) and, for hubert-base, the GroupNorm of the first conv layer see the whole window, so it
is NOT streaming-consistent: metadata `streaming_consistent=false`, and `context` is a recommended window, not a
trained one. If the checkpoint's feature extractor normalizes the waveform (do_normalize), the per-window
normalization is put in the graph so the runtime can feed raw samples.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn

from .model import HOP, RECEPTIVE_FIELD
from .onnx_io import contract_metadata, export_module


class HubertContract(nn.Module):
    def __init__(self, model, normalize: bool):
        super().__init__()
        self.model = model
        self.normalize = normalize

    def forward(self, input_values):
        x = input_values
        if self.normalize:
            x = (x - x.mean(-1, keepdim=True)) / torch.sqrt(x.var(-1, keepdim=True, unbiased=False) + 1e-7)
        return self.model(x).last_hidden_state


def geometry(config) -> tuple[int, int]:
    """(hop, receptive field) in samples of the conv front-end."""
    hop, rf = 1, 1
    for k, s in zip(config.conv_kernel, config.conv_stride):
        rf += (k - 1) * hop
        hop *= s
    return hop, rf


def _wants_normalize(src: str) -> bool:
    p = Path(src) / "preprocessor_config.json"
    if p.is_file():
        return bool(json.loads(p.read_text()).get("do_normalize", False))
    try:
        from transformers import AutoFeatureExtractor

        return bool(getattr(AutoFeatureExtractor.from_pretrained(src), "do_normalize", False))
    except Exception:
        return False


def export_pretrained(src: str, out: Path, context: int = 100, lookahead: int = 4, random_init: bool = False,
                      config=None, normalize: bool | None = None) -> Path:
    from transformers import HubertConfig, HubertModel  # heavy: only the pretrained export loads it

    if config is None:
        try:
            config = HubertConfig.from_pretrained(src)
        except OSError as e:
            raise SystemExit(f"export-hubert: cannot load the config of {src!r} ({e.__class__.__name__}): give a "
                             f"local checkpoint directory, or a hub id that is in the local Hugging Face cache "
                             f"(the build machines cannot download)") from e
    config._attn_implementation = "eager"
    hop, rf = geometry(config)
    if (hop, rf) != (HOP, RECEPTIVE_FIELD):
        raise ValueError(f"{src}: conv front-end has hop {hop} and receptive field {rf}; the runtime needs "
                         f"{HOP} and {RECEPTIVE_FIELD}")
    if random_init:
        torch.manual_seed(0)
        model = HubertModel(config)
        version = f"random-init:{src}"
    else:
        model = HubertModel.from_pretrained(src, config=config)
        version = f"pretrained:{src}"
    if normalize is None:
        normalize = False if random_init else _wants_normalize(src)
    meta = contract_metadata(
        version, config.hidden_size, context, lookahead, streaming_consistent="false",
        normalize_input=str(normalize).lower(),
        description=("RANDOM WEIGHTS (export-path test) " if random_init else "") +
                    f"HuBERT {src}, full HubertModel graph, not trained with limited context")
    return export_module(HubertContract(model.eval(), normalize), Path(out), meta)
