"""The expression adapter (paper Sec. 3.1, Table 4), in a streaming form.

features [B, 2T, D] (50 Hz) --stride-2 conv--> [B, T, d] (25 Hz) --audio Conformers--> h
identity track [B, Ti, 52] --conv + conditional LayerNorm, time average--> identity vector [B, I]
style track [B, Ts, 52] --Conformers, time average--> style embedding [B, S]
h + W [identity, style] --residual Conformer decoder--> sigmoid --> blendshapes [B, T, 52]

Streaming: the audio path is strictly causal with a bounded receptive field. The down-sampling conv is kernel 2,
stride 2 (output frame t reads feature frames 2t, 2t+1); every Conformer's self-attention sees frames
t - band .. t only (relative position bias, no absolute positions) and its depthwise conv is causal (kernel k,
k - 1 frames of left padding). The receptive field is R = sum over audio/decoder layers of (band + k - 1) output
frames; with `context >= R`, the runtime's windows (context + step frames, last `step` outputs taken) give the same
numbers as one pass over the whole utterance. Normalisation is per frame (LayerNorm), never over time.
The style and identity encoders run offline on the reference track (once per profile), not in the runtime graph.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .molora import AConv1d, ALinear

N_OUT = 52


@dataclass
class ExpressionConfig:
    feature_dim: int = 64
    width: int = 128
    heads: int = 4
    audio_layers: int = 2
    decoder_layers: int = 2
    style_layers: int = 2
    conv_kernel: int = 5
    band: int = 4            # attention: frames t-band .. t
    ff_mult: int = 2
    identity_dim: int = 128
    style_dim: int = 128
    dropout: float = 0.1
    use_identity: bool = True   # False: ablation "w/o identity encoder" (identity vector = 0)
    use_style: bool = True      # False: ablation "w/o style encoder" (style embedding = 0)

    def receptive_field(self) -> int:
        return (self.audio_layers + self.decoder_layers) * (self.band + self.conv_kernel - 1)

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(d: dict) -> "ExpressionConfig":
        return ExpressionConfig(**{k: v for k, v in d.items() if k in ExpressionConfig.__dataclass_fields__})


class FeedForward(nn.Module):
    def __init__(self, d, mult, p):
        super().__init__()
        self.norm = nn.LayerNorm(d)
        self.l1 = ALinear(d, mult * d)
        self.l2 = ALinear(mult * d, d)
        self.drop = nn.Dropout(p)

    def forward(self, x):
        return self.drop(self.l2(self.drop(F.silu(self.l1(self.norm(x))))))


class BandAttention(nn.Module):
    """Multi-head self-attention over frames t-band..t (band=None: full, non-causal) with a learned relative
    position bias per head and offset."""

    def __init__(self, d, heads, band, p):
        super().__init__()
        self.h, self.band = heads, band
        self.norm = nn.LayerNorm(d)
        self.qkv = ALinear(d, 3 * d)
        self.proj = ALinear(d, d)
        self.drop = nn.Dropout(p)
        if band is not None:
            self.rel = nn.Parameter(torch.zeros(heads, band + 1))

    def forward(self, x):
        b, t, d = x.shape[0], x.shape[1], x.shape[2]
        h = self.h
        q, k, v = self.qkv(self.norm(x)).chunk(3, dim=-1)
        q, k, v = (z.reshape(b, -1, h, d // h).transpose(1, 2) for z in (q, k, v))
        att = q @ k.transpose(-1, -2) / (d // h) ** 0.5
        if self.band is not None:
            idx = torch.arange(t, device=x.device)
            off = idx.unsqueeze(1) - idx.unsqueeze(0)          # query - key
            ok = (off >= 0) & (off <= self.band)
            bias = self.rel[:, off.clamp(0, self.band)]          # [h, t, t]
            att = att + bias.unsqueeze(0)
            att = att.masked_fill(~ok, float("-inf"))
        att = torch.softmax(att, dim=-1)
        y = (att @ v).transpose(1, 2).reshape(b, -1, d)
        return self.drop(self.proj(y))


class ConvModule(nn.Module):
    def __init__(self, d, k, causal, p):
        super().__init__()
        self.k, self.causal = k, causal
        self.norm = nn.LayerNorm(d)
        self.pw1 = ALinear(d, 2 * d)
        self.dw = AConv1d(d, d, k, groups=d)
        self.norm2 = nn.LayerNorm(d)
        self.pw2 = ALinear(d, d)
        self.drop = nn.Dropout(p)

    def forward(self, x):
        y = F.glu(self.pw1(self.norm(x)), dim=-1).transpose(1, 2)
        pad = (self.k - 1, 0) if self.causal else ((self.k - 1) // 2, self.k // 2)
        y = self.dw(F.pad(y, pad)).transpose(1, 2)
        return self.drop(self.pw2(F.silu(self.norm2(y))))


class Conformer(nn.Module):
    def __init__(self, d, heads, k, band, ff_mult, p, causal=True):
        super().__init__()
        self.ff1 = FeedForward(d, ff_mult, p)
        self.att = BandAttention(d, heads, band, p)
        self.conv = ConvModule(d, k, causal, p)
        self.ff2 = FeedForward(d, ff_mult, p)
        self.norm = nn.LayerNorm(d)

    def forward(self, x):
        x = x + 0.5 * self.ff1(x)
        x = x + self.att(x)
        x = x + self.conv(x)
        x = x + 0.5 * self.ff2(x)
        return self.norm(x)


class CondLayerNorm(nn.Module):
    """LayerNorm over channels whose gain and bias are predicted from a conditioning vector."""

    def __init__(self, d, cond):
        super().__init__()
        self.d = d
        self.g = ALinear(cond, d)
        self.b = ALinear(cond, d)
        nn.init.zeros_(self.g.weight); nn.init.ones_(self.g.bias)
        nn.init.zeros_(self.b.weight); nn.init.zeros_(self.b.bias)

    def forward(self, x, c):  # x [B, T, d], c [B, cond]
        return F.layer_norm(x, (self.d,)) * self.g(c).unsqueeze(1) + self.b(c).unsqueeze(1)


class IdentityEncoder(nn.Module):
    """Two conv1d (kernel 5) layers with conditional LayerNorm (conditioned on the track's time mean, i.e. the rest
    face) over a [T, 52] track, averaged over time -> identity vector."""

    def __init__(self, cfg: ExpressionConfig):
        super().__init__()
        d, k = cfg.width, cfg.conv_kernel
        self.c1 = AConv1d(N_OUT, d, k, padding=k // 2)
        self.n1 = CondLayerNorm(d, N_OUT)
        self.c2 = AConv1d(d, d, k, padding=k // 2)
        self.n2 = CondLayerNorm(d, N_OUT)
        self.out = ALinear(d, cfg.identity_dim)

    def forward(self, track):  # [B, T, 52]
        c = track.mean(1)
        x = F.relu(self.n1(self.c1(track.transpose(1, 2)).transpose(1, 2), c))
        x = F.relu(self.n2(self.c2(x.transpose(1, 2)).transpose(1, 2), c))
        return self.out(x.mean(1))


class StyleEncoder(nn.Module):
    """Conformers (full attention, offline) over a reference expression sequence, averaged -> style embedding."""

    def __init__(self, cfg: ExpressionConfig):
        super().__init__()
        d = cfg.width
        self.inp = ALinear(N_OUT, d)
        self.layers = nn.ModuleList(Conformer(d, cfg.heads, cfg.conv_kernel, None, cfg.ff_mult, cfg.dropout,
                                              causal=False) for _ in range(cfg.style_layers))
        self.out = ALinear(d, cfg.style_dim)

    def forward(self, track):
        x = self.inp(track)
        for l in self.layers:
            x = l(x)
        return self.out(x.mean(1))


class ExpressionAdapter(nn.Module):
    def __init__(self, cfg: ExpressionConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.width
        self.down = AConv1d(cfg.feature_dim, d, 2, stride=2)
        self.in_norm = nn.LayerNorm(d)
        self.audio = nn.ModuleList(Conformer(d, cfg.heads, cfg.conv_kernel, cfg.band, cfg.ff_mult, cfg.dropout)
                                   for _ in range(cfg.audio_layers))
        self.identity_encoder = IdentityEncoder(cfg)
        self.style_encoder = StyleEncoder(cfg)
        self.cond = ALinear(cfg.identity_dim + cfg.style_dim, d)
        self.decoder = nn.ModuleList(Conformer(d, cfg.heads, cfg.conv_kernel, cfg.band, cfg.ff_mult, cfg.dropout)
                                     for _ in range(cfg.decoder_layers))
        self.head = ALinear(d, N_OUT)
        # Zero points of the exported `identity` / `style` inputs: the neutral training mean, so that the
        # runtime's default (zeros, before a profile is loaded) is the average neutral face.
        self.register_buffer("identity_ref", torch.zeros(cfg.identity_dim))
        self.register_buffer("style_ref", torch.zeros(cfg.style_dim))

    def encode_reference(self, identity_track, style_track):
        b = identity_track.shape[0]
        i = (self.identity_encoder(identity_track) if self.cfg.use_identity
             else identity_track.new_zeros(b, self.cfg.identity_dim))
        s = (self.style_encoder(style_track) if self.cfg.use_style
             else style_track.new_zeros(b, self.cfg.style_dim))
        return i, s

    def decode(self, features, identity, style):
        """features [B, 2T, D], identity [B, I], style [B, S] (absolute vectors) -> [B, T, 52]."""
        x = self.down(features.transpose(1, 2)).transpose(1, 2)
        x = self.in_norm(x)
        for l in self.audio:
            x = l(x)
        x = x + self.cond(torch.cat([identity, style], dim=-1)).unsqueeze(1)
        for l in self.decoder:
            x = l(x)
        return torch.sigmoid(self.head(x))

    def forward(self, features, identity_track, style_track):
        i, s = self.encode_reference(identity_track, style_track)
        return self.decode(features, i, s)


class StreamingExport(nn.Module):
    """The runtime graph: features [1, 2T, D], identity [1, I], style [1, S] (offsets from the model's zero points)
    -> blendshapes [1, T, 52]."""

    def __init__(self, model: ExpressionAdapter):
        super().__init__()
        self.m = model

    def forward(self, features, identity, style):
        return self.m.decode(features, identity + self.m.identity_ref, style + self.m.style_ref)


def count_params(m: nn.Module, trainable_only=False) -> int:
    return sum(p.numel() for p in m.parameters() if p.requires_grad or not trainable_only)


def runtime_macs(cfg: ExpressionConfig, out_frames: int) -> int:
    """Multiply-accumulates of one runtime call (audio path + decoder) on `out_frames` output frames."""
    d, t = cfg.width, out_frames
    w = min(cfg.band + 1, t)
    per_layer = (2 * 2 * d * cfg.ff_mult * d        # two half-step FFNs
                 + 4 * d * d + 2 * w * d           # qkv + proj, scores + weighted sum (banded)
                 + 2 * d * d + d * cfg.conv_kernel + d * d)  # conv module
    layers = cfg.audio_layers + cfg.decoder_layers
    return t * (2 * cfg.feature_dim * d + layers * per_layer + d * N_OUT)
