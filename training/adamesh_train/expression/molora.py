"""MoLoRA (paper Sec. 3.1, eq. 1): low-rank adaptation of every linear and conv1d layer with a learned mixture of
rank branches, mergeable into the weights after adaptation.

W = W0 + sum_i g_i * (alpha / r_i) * B_i A_i      (eq. 1 with learned mixture gates g_i, initialised to 1)

- Linear W0 [m, n]: A_i [r_i, n], B_i [m, r_i].
- Conv1d W0 [m, n/groups, k]: the convolution is a linear map of each sliding window (n/groups * k values), so
  A_i [r_i, n/groups * k], B_i [m, r_i] and Delta W_i = (B_i A_i).view(m, n/groups, k). (The paper writes a
  (m k / r) x (r k) by (r k) x (n r) factorisation; that has more parameters than W0 at r = 32, so the sliding-window
  form is used; it is the "multiple linear transformations with sliding receptive windows" view of the same text.)
- B_i starts at zero, so adaptation starts from the pre-trained function exactly.

Modes (for the ablations): "molora" (ranks [4, 8, 16, 32]), "lora" (one rank), "full" (every weight trainable),
"none". `merge()` folds the branches into W0 and removes them.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

DEFAULT_RANKS = (4, 8, 16, 32)
ALPHA = 8.0


class _Adaptable:
    """Mixin for nn.Linear / nn.Conv1d: optional low-rank branches added to the weight."""

    def _init_lora(self):
        self.lora_A = nn.ParameterList()
        self.lora_B = nn.ParameterList()
        self.lora_gate = None
        self.lora_ranks: list[int] = []

    def _dims(self) -> tuple[int, int]:
        w = self.weight
        return w.shape[0], int(w[0].numel())

    def add_lora(self, ranks) -> None:
        m, n = self._dims()
        self.lora_ranks = []
        self.lora_A = nn.ParameterList()
        self.lora_B = nn.ParameterList()
        for r in ranks:
            r = int(min(r, m, n))
            a = torch.empty(r, n, device=self.weight.device)
            nn.init.kaiming_uniform_(a, a=math.sqrt(5))
            self.lora_A.append(nn.Parameter(a))
            self.lora_B.append(nn.Parameter(torch.zeros(m, r, device=self.weight.device)))
            self.lora_ranks.append(r)
        self.lora_gate = nn.Parameter(torch.ones(len(self.lora_ranks), device=self.weight.device))

    def has_lora(self) -> bool:
        return len(self.lora_ranks) > 0

    def delta(self) -> torch.Tensor:
        d = None
        for i, r in enumerate(self.lora_ranks):
            t = self.lora_gate[i] * (ALPHA / r) * (self.lora_B[i] @ self.lora_A[i])
            d = t if d is None else d + t
        return d.view_as(self.weight)

    def effective_weight(self) -> torch.Tensor:
        return self.weight + self.delta() if self.has_lora() else self.weight

    @torch.no_grad()
    def merge(self) -> None:
        if self.has_lora():
            self.weight.add_(self.delta())
        self._init_lora()

    def lora_state(self) -> dict[str, torch.Tensor]:
        out = {}
        for i, r in enumerate(self.lora_ranks):
            out[f"A{i}"] = self.lora_A[i].detach()
            out[f"B{i}"] = self.lora_B[i].detach()
        if self.has_lora():
            out["gate"] = self.lora_gate.detach()
        return out


class ALinear(nn.Linear, _Adaptable):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._init_lora()

    def forward(self, x):
        return F.linear(x, self.effective_weight(), self.bias)


class AConv1d(nn.Conv1d, _Adaptable):
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self._init_lora()

    def forward(self, x):
        return F.conv1d(x, self.effective_weight(), self.bias, self.stride, self.padding, self.dilation,
                        self.groups)


def adaptable_layers(model: nn.Module):
    return [(n, m) for n, m in model.named_modules() if isinstance(m, _Adaptable)]


AUDIO_PATH = ("down", "audio.")  # the speech path: the stride-2 conv and the audio Conformers


def frozen_prefixes(mode: str, adapt_audio: bool = False) -> tuple[str, ...]:
    """Layers without low-rank branches (`skip` of setup_adaptation): the speech path unless `adapt_audio` or mode
    "full". Measured: adapting it on ~13 s forgets the p/b/m closure (ps009 93 % -> 59 %, ps028 79 % -> 42 %)."""
    return () if adapt_audio or mode == "full" else AUDIO_PATH


def setup_adaptation(model: nn.Module, mode: str, ranks=DEFAULT_RANKS, rank: int = 8,
                     skip: tuple[str, ...] = ()) -> list[nn.Parameter]:
    """Freezes the model and returns the trainable parameters for `mode` (molora | lora | full). `skip`: module name
    prefixes that get no branches (e.g. AUDIO_PATH: keep the pre-trained speech path, adapt the rest)."""
    for p in model.parameters():
        p.requires_grad_(False)
    if mode == "full":
        params = [p for p in model.parameters()]
        for p in params:
            p.requires_grad_(True)
        return params
    if mode not in ("molora", "lora"):
        raise ValueError(f"unknown adaptation mode {mode!r} (molora, lora, full)")
    rs = tuple(ranks) if mode == "molora" else (rank,)
    params = []
    for n, m in adaptable_layers(model):
        if any(n.startswith(k) for k in skip):
            continue
        m.add_lora(rs)
        params += list(m.lora_A) + list(m.lora_B) + [m.lora_gate]
    return params


def merge_all(model: nn.Module) -> None:
    for _, m in adaptable_layers(model):
        m.merge()


def lora_tensors(model: nn.Module) -> dict[str, torch.Tensor]:
    out = {}
    for name, m in adaptable_layers(model):
        for k, v in m.lora_state().items():
            out[f"{name}.lora.{k}"] = v
    return out


def load_lora_tensors(model: nn.Module, tensors: dict[str, torch.Tensor]) -> None:
    """Recreates the branches from saved tensors (shapes give the ranks) and loads them."""
    layers = dict(adaptable_layers(model))
    by_layer: dict[str, dict[str, torch.Tensor]] = {}
    for k, v in tensors.items():
        name, _, sub = k.partition(".lora.")
        if name not in layers:
            raise KeyError(f"profile has LoRA tensors for unknown layer {name!r}")
        by_layer.setdefault(name, {})[sub] = v
    for name, d in by_layer.items():
        m = layers[name]
        n = sum(1 for s in d if s.startswith("A"))
        m.add_lora([d[f"A{i}"].shape[0] for i in range(n)])
        with torch.no_grad():
            for i in range(n):
                m.lora_A[i].copy_(d[f"A{i}"])
                m.lora_B[i].copy_(d[f"B{i}"])
            m.lora_gate.copy_(d["gate"])
