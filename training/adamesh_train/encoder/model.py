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
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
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
    from transformers import HubertConfig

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


class StreamingHubert(nn.Module):
    """input_values [B, S] at 16 kHz -> last_hidden_state [B, T, D] at 50 Hz; plus a phone head for training."""

    def __init__(self, cfg: EncoderConfig):
        super().__init__()
        from transformers import HubertModel

        self.cfg = cfg
        self.hubert = HubertModel(hubert_config(cfg))
        self.phone_head = nn.Linear(cfg.hidden, cfg.n_phones)

    def features(self, input_values: torch.Tensor) -> torch.Tensor:
        h = self.hubert
        x = h.feature_extractor(input_values).transpose(1, 2)
        x = h.feature_projection(x)
        enc = h.encoder
        x = x + enc.pos_conv_embed(x)
        x = enc.dropout(x)
        t = x.shape[1]
        for layer, lo, hi in zip(enc.layers, self.cfg.left, self.cfg.right):
            x = layer(x, attention_mask=band_mask(t, lo, hi, x.device, x.dtype))
        return enc.layer_norm(x)

    def forward(self, input_values: torch.Tensor) -> torch.Tensor:
        return self.features(input_values)


class ExportWrapper(nn.Module):
    """What goes into the ONNX file: features only (the phone head stays in the checkpoint)."""

    def __init__(self, model: StreamingHubert):
        super().__init__()
        self.model = model

    def forward(self, input_values):
        return self.model.features(input_values)


def n_frames(n_samples: int) -> int:
    return 0 if n_samples < RECEPTIVE_FIELD else (n_samples - RECEPTIVE_FIELD) // HOP + 1
