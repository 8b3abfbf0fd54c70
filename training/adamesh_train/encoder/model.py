"""The streaming HuBERT: transformers' HubertModel (raw-waveform conv front-end, feature projection, convolutional
position embedding, pre-LN transformer), run with a banded self-attention mask so that every frame only sees the
left context and lookahead it has at run time.

The parameters are exactly those of a `HubertModel(config)` (the state dict loads into one), only the forward is
ours: the encoder's layers get a [T, T] additive band mask instead of a padding mask. Per layer i a frame t
attends to frames [t - left[i], t + right[i]]; the position conv (kernel K, HuBERT's "same" padding) sees
[t - K//2, t + K//2 - (1 if K even else 0)]. The whole stack therefore depends only on the input frames
[t - context, t + lookahead] with context = sum(left) + K//2 and lookahead = sum(right) + (K//2 - (K+1)%2), and a
window of `context + step + lookahead` frames reproduces the full-utterance features of its `step` frames exactly
(tested). The conv front-end has no padding and per-frame LayerNorm (feat_extract_norm="layer"), so frame t reads
samples [320 t, 320 t + 400) only.

Training only (never in the exported graph): a phone head, and HuBERT's masked prediction parts (the learned mask
embedding that replaces span-masked projected conv features, a projection and unit embeddings scored by cosine
similarity / 0.1 against MFCC k-means units, mfcc.py).
"""
from __future__ import annotations

from contextlib import contextmanager
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

HOP = 320
RECEPTIVE_FIELD = 400
SAMPLE_RATE = 16000
FRAME_RATE = 50


@dataclass
class EncoderConfig:
    hidden: int = 256
    heads: int = 4
    ffn: int = 1024
    conv_dim: tuple = (32, 64, 128, 128, 128, 128, 128)
    pos_kernel: int = 3
    pos_groups: int = 16
    left: tuple = (8, 8, 8)    # attention left context per layer (frames)
    right: tuple = (1, 1, 1)   # attention lookahead per layer (frames)
    dropout: float = 0.1
    n_phones: int = 40
    n_units: int = 100        # masked prediction: number of k-means units (training only, not exported)
    unit_dim: int = 128       # masked prediction: projection / cluster embedding size

    @property
    def layers(self) -> int:
        return len(self.left)

    @property
    def context(self) -> int:
        return sum(self.left) + self.pos_kernel // 2

    @property
    def lookahead(self) -> int:
        return sum(self.right) + self.pos_kernel // 2 - (1 - self.pos_kernel % 2)

    def to_json(self) -> dict:
        d = asdict(self)
        d["conv_dim"], d["left"], d["right"] = list(self.conv_dim), list(self.left), list(self.right)
        return d

    @classmethod
    def from_json(cls, d: dict) -> "EncoderConfig":
        d = dict(d)
        for k in ("conv_dim", "left", "right"):
            d[k] = tuple(d[k])
        return cls(**d)


def hubert_config(cfg: EncoderConfig):
    from transformers import HubertConfig  # heavy: loaded when a model is built

    if len(cfg.left) != len(cfg.right):
        raise ValueError("left and right must list one value per layer")
    hc = HubertConfig(
        hidden_size=cfg.hidden, num_hidden_layers=cfg.layers, num_attention_heads=cfg.heads,
        intermediate_size=cfg.ffn, conv_dim=tuple(cfg.conv_dim), conv_stride=(5, 2, 2, 2, 2, 2, 2),
        conv_kernel=(10, 3, 3, 3, 3, 2, 2), conv_bias=False, feat_extract_norm="layer",
        num_conv_pos_embeddings=cfg.pos_kernel, num_conv_pos_embedding_groups=cfg.pos_groups,
        do_stable_layer_norm=True, hidden_dropout=cfg.dropout, attention_dropout=cfg.dropout,
        activation_dropout=cfg.dropout, feat_proj_dropout=cfg.dropout, layerdrop=0.0,
        mask_time_prob=0.0, mask_feature_prob=0.0,
    )
    hc._attn_implementation = "eager"
    return hc


def band_mask(t: int, left: int, right: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Additive mask [1, 1, t, t]: 0 where -left <= key - query <= right, a large negative number elsewhere."""
    idx = torch.arange(t, device=device)
    rel = idx.unsqueeze(0) - idx.unsqueeze(1)
    ok = (rel >= -left) & (rel <= right)
    neg = torch.tensor(torch.finfo(dtype).min / 2, dtype=dtype, device=device)
    zero = torch.zeros((), dtype=dtype, device=device)
    return torch.where(ok, zero, neg).unsqueeze(0).unsqueeze(0)


# parameters added for the masked prediction objective; a checkpoint without them loads (they are initialised)
MASKED_PREDICTION_PARAMS = ("hubert.masked_spec_embed", "unit_proj.weight", "unit_proj.bias", "unit_emb")
UNIT_TEMPERATURE = 0.1


class StreamingHubert(nn.Module):
    """input_values [B, S] at 16 kHz -> last_hidden_state [B, T, D] at 50 Hz; plus, for training only, a phone head
    and HuBERT's masked prediction parts: the learned mask embedding (HubertModel's `masked_spec_embed`, the same
    state-dict key HubertModel has with mask_time_prob > 0), a projection and the unit embeddings."""

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        from transformers import HubertModel  # heavy: loaded when a model is built

        self.cfg = cfg
        self.hubert = HubertModel(hubert_config(cfg))
        self.phone_head = nn.Linear(cfg.hidden, cfg.n_phones)
        # Initialised from their own seed, leaving the global RNG untouched: a model built with the same seed has
        # the same HuBERT and phone-head weights as before these parameters existed.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(20261213)
            self.hubert.masked_spec_embed = nn.Parameter(torch.empty(cfg.hidden).uniform_())  # HF's init
            self.unit_proj = nn.Linear(cfg.hidden, cfg.unit_dim)
            self.unit_emb = nn.Parameter(torch.randn(cfg.n_units, cfg.unit_dim))

    def unit_logits(self, hidden: torch.Tensor) -> torch.Tensor:
        """HuBERT's prediction head: cosine similarity of the projected hidden states [.., D] with the unit
        embeddings, divided by the temperature 0.1 -> logits [.., n_units]."""
        e = F.normalize(self.unit_proj(hidden), dim=-1)
        return e @ F.normalize(self.unit_emb, dim=-1).T / UNIT_TEMPERATURE

    def features(self, input_values: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """`mask` [B, T] bool (training only): frames whose projected conv features are replaced by the learned
        mask embedding before the position conv and the transformer (HubertModel._mask_hidden_states)."""
        h = self.hubert
        x = h.feature_extractor(input_values).transpose(1, 2)
        x = h.feature_projection(x)
        if mask is not None:
            x = torch.where(mask.unsqueeze(-1), h.masked_spec_embed.to(x.dtype), x)
        enc = h.encoder
        x = x + enc.pos_conv_embed(x)
        x = enc.dropout(x)
        t = x.shape[1]
        for layer, lo, hi in zip(enc.layers, self.cfg.left, self.cfg.right):
            x = layer(x, attention_mask=band_mask(t, lo, hi, x.device, x.dtype))
        return enc.layer_norm(x)

    def forward(self, input_values: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        return self.features(input_values, mask)

    @contextmanager
    def without_masked_prediction(self):
        """Detaches the masked prediction parameters for the duration (the ONNX export): the traced graph, its
        initializers and their generated names are exactly those of the model before these parameters existed,
        so an export is byte-identical to one made by the earlier code. Restored afterwards, in the same order."""
        emb = self.hubert._parameters.pop("masked_spec_embed")
        proj = self._modules.pop("unit_proj")
        units = self._parameters.pop("unit_emb")
        try:
            yield self
        finally:
            self.hubert._parameters["masked_spec_embed"] = emb
            self._modules["unit_proj"] = proj
            self._parameters["unit_emb"] = units

    def load_state_dict_compat(self, sd: dict) -> list[str]:
        """Loads a checkpoint's state dict; one made before the masked prediction objective (no mask embedding,
        no unit head) loads too, keeping this model's initial values for those. Returns the missing keys."""
        missing, unexpected = self.load_state_dict(sd, strict=False)
        bad = [k for k in missing if k not in MASKED_PREDICTION_PARAMS]
        if bad or unexpected:
            raise RuntimeError(f"state dict mismatch: missing {bad}, unexpected {list(unexpected)}")
        return list(missing)


class ExportWrapper(nn.Module):
    """What goes into the ONNX file: features only, never masked (the phone head, the mask embedding and the unit
    head stay in the checkpoint)."""

    def __init__(self, model: StreamingHubert):
        super().__init__()
        self.model = model

    def forward(self, input_values):
        return self.model.features(input_values)


def n_frames(n_samples: int) -> int:
    return 0 if n_samples < RECEPTIVE_FIELD else (n_samples - RECEPTIVE_FIELD) // HOP + 1
