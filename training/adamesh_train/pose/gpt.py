"""Pose GPT: a causal transformer over VQ pose codes (AdaMesh Sec. 3.2), sized for the runtime (4 layers x 256).

Token n produces the pose frames [n w, (n + 1) w). Its input is the sum of
    tok_emb(code n-1)            (BOS id = codebook_size for n = 0),
    audio(n)                     = Linear(flatten_over_2w_frames(GELU(Linear([features_t, (mel_t - mu) / sigma]))))
                                   over the window that ENDS where the token starts: 50 Hz frames [2 (n-1) w, 2 n w)
                                   (all zeros, raw, for n = 0); so pose never waits for future audio,
    style_proj(style)            style = the pose style embedding (E wide) = style_mlp(one-hot of the neutral persona),
and it predicts code n (teacher-forced cross-entropy). Pre-LN blocks; rotary position embedding (half-split layout,
base 10000, angle = absolute position x base^(-2i/Dh)) applied to q and k, keys cached already rotated; sliding
attention window: token n attends tokens (n - C, n], C = max_context, in training and at run time, so the rolling
KV cache of the step graph is exact (equals the full forward at every position, also past C).

Variants (ablations): `mel_only` (encoder features multiplied by zero), `regress` (no VQ-VAE: the input is the
previous w pose frames, the output the next w frames, L1 + velocity loss).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ..common import log, save_atomic, sha256_file, torch_threads
from .data import load_items
from .descriptor import DIM, pose_descriptor, robust_scale
from .vq import load_vq


@dataclass
class GPTConfig:
    codebook_size: int = 256
    w: int = 4
    feat_dim: int = 256
    mel_bins: int = 40
    n_styles: int = 240
    style_dim: int = 64
    d: int = 256
    layers: int = 4
    heads: int = 4
    max_context: int = 32
    frame_dim: int = 128
    dropout: float = 0.1
    variant: str = "full"
    rope_base: float = 10000.0
    code_dropout: float = 0.0  # training only: each previous-code input replaced by a random code with this probability
    style_input: str = "onehot"  # "onehot" (1.0.0 / 2.0.0) or "descriptor" (3.0.0: the persona's pose descriptor)
    desc_dim: int = 0  # style_input "descriptor": width of the normalised descriptor (+ mean pose) per persona
    style_noise: float = 0.0  # training only: Gaussian noise added to the normalised descriptor (a short reference)

    @property
    def head_dim(self):
        return self.d // self.heads

    @property
    def bos_id(self):
        return self.codebook_size


def rope_cos_sin(pos: torch.Tensor, head_dim: int, base: float):
    """pos float [N] -> cos, sin [N, head_dim / 2]."""
    inv = base ** (-torch.arange(0, head_dim // 2, dtype=torch.float32) * 2.0 / head_dim)
    ang = pos.float()[:, None] * inv[None]
    return torch.cos(ang), torch.sin(ang)


def apply_rope(x, cos, sin):  # x [..., N, Dh]
    h = x.shape[-1] // 2
    x1, x2 = x[..., :h], x[..., h:]
    return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)


class Block(nn.Module):
    def __init__(self, cfg: GPTConfig):
        super().__init__()
        d = cfg.d
        self.cfg = cfg
        self.ln1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.ln2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, 4 * d), nn.GELU(), nn.Linear(4 * d, d))
        self.drop = nn.Dropout(cfg.dropout)

    def _qkv(self, x, cos, sin):
        B, N, _ = x.shape
        H, Dh = self.cfg.heads, self.cfg.head_dim
        q, k, v = self.qkv(self.ln1(x)).view(B, N, 3, H, Dh).permute(2, 0, 3, 1, 4)
        return apply_rope(q, cos, sin), apply_rope(k, cos, sin), v

    def forward(self, x, cos, sin, mask):
        q, k, v = self._qkv(x, cos, sin)
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=self.cfg.dropout if self.training else 0.0)
        B, H, N, Dh = a.shape
        x = x + self.drop(self.proj(a.transpose(1, 2).reshape(B, N, H * Dh)))
        return x + self.drop(self.mlp(self.ln2(x)))

    def step(self, x, cos, sin, past_k, past_v, valid):
        """x [1, 1, d]; past_k/v [H, C, Dh]; valid bool [C] over the present slots."""
        q, k, v = self._qkv(x, cos, sin)  # [1, H, 1, Dh]
        pk = torch.cat([past_k[:, 1:], k[0]], dim=1)
        pv = torch.cat([past_v[:, 1:], v[0]], dim=1)
        s = (q[0] @ pk.transpose(1, 2)) / math.sqrt(self.cfg.head_dim)  # [H, 1, C]
        s = s.masked_fill(~valid[None, None], float("-inf"))
        a = torch.softmax(s, dim=-1) @ pv  # [H, 1, Dh]
        x = x + self.proj(a.transpose(0, 1).reshape(1, 1, -1))
        return x + self.mlp(self.ln2(x)), pk, pv


class PoseGPT(nn.Module):
    def __init__(self, cfg: GPTConfig, mel_mean=None, mel_std=None, pose_mean=None, pose_scale=None):
        super().__init__()
        self.cfg = cfg
        d, E = cfg.d, cfg.style_dim
        self.register_buffer("mel_mean", torch.zeros(cfg.mel_bins) if mel_mean is None else torch.as_tensor(mel_mean).float())
        self.register_buffer("mel_std", torch.ones(cfg.mel_bins) if mel_std is None else torch.as_tensor(mel_std).float())
        self.register_buffer("pose_mean", torch.zeros(3) if pose_mean is None else torch.as_tensor(pose_mean).float())
        self.register_buffer("pose_scale", torch.ones(3) if pose_scale is None else torch.as_tensor(pose_scale).float())
        if cfg.style_input == "descriptor":
            # the training personas' normalised pose descriptors (descriptor.py), set by train_gpt
            self.register_buffer("style_table", torch.zeros(cfg.n_styles, cfg.desc_dim))
            self.style_mlp = nn.Sequential(nn.Linear(cfg.desc_dim, E), nn.SiLU(), nn.Linear(E, E))
        else:
            self.style_mlp = nn.Sequential(nn.Linear(cfg.n_styles, E), nn.SiLU(), nn.Linear(E, E))
        self.style_proj = nn.Linear(E, d)
        if cfg.variant == "regress":
            self.tok = nn.Linear(3 * cfg.w, d)
            self.bos = nn.Parameter(torch.zeros(d))
        else:
            self.tok = nn.Embedding(cfg.codebook_size + 1, d)
        self.frame_proj = nn.Linear(cfg.feat_dim + cfg.mel_bins, cfg.frame_dim)
        self.audio_proj = nn.Linear(2 * cfg.w * cfg.frame_dim, d)
        self.blocks = nn.ModuleList([Block(cfg) for _ in range(cfg.layers)])
        self.ln_f = nn.LayerNorm(d)
        self.head = nn.Linear(d, 3 * cfg.w if cfg.variant == "regress" else cfg.codebook_size)
        self.drop = nn.Dropout(cfg.dropout)

    def style_embedding(self, style_index):
        """int64 [B] -> the E-wide pose style embedding (what the ONNX `style` input takes). With style_input
        "descriptor" the MLP reads the persona's normalised pose descriptor (noised while training)."""
        if self.cfg.style_input == "descriptor":
            x = self.style_table[style_index]
            if self.training and self.cfg.style_noise > 0:
                x = x + self.cfg.style_noise * torch.randn_like(x)
            return self.style_mlp(x)
        return self.style_mlp(F.one_hot(style_index, self.cfg.n_styles).float())

    def audio(self, features, mel):  # [B, N, 2w, D], [B, N, 2w, M]
        if self.cfg.variant == "mel_only":
            features = features * 0.0
        m = (mel - self.mel_mean) / self.mel_std
        h = F.gelu(self.frame_proj(torch.cat([features, m], dim=-1)))
        return self.audio_proj(h.flatten(-2))

    def embed_prev(self, prev):
        if self.cfg.variant == "regress":  # prev: float [B, N, 3w] normalized pose, NaN rows = BOS
            bos = torch.isnan(prev[..., :1])
            return torch.where(bos, self.bos, self.tok(torch.nan_to_num(prev)))
        return self.tok(prev)

    def forward(self, prev, features, mel, style_emb):
        B, N = prev.shape[:2]
        x = self.embed_prev(prev) + self.audio(features, mel) + self.style_proj(style_emb)[:, None]
        x = self.drop(x)
        cos, sin = rope_cos_sin(torch.arange(N), self.cfg.head_dim, self.cfg.rope_base)
        i = torch.arange(N)
        mask = (i[None] <= i[:, None]) & (i[:, None] - i[None] < self.cfg.max_context)
        for b in self.blocks:
            x = b(x, cos, sin, mask)
        return self.head(self.ln_f(x))

    def step(self, prev, position, features, mel, style, past_key, past_value, past_length):
        """One token. prev: code int64 [1, 1] (or pose chunk for regress); position int64 [1]; features [1, 2w, D];
        mel [1, 2w, M]; style [1, E]; past_* [L, H, C, Dh]; past_length int64 [1] -> logits [1, K], present_*."""
        C = self.cfg.max_context
        x = self.embed_prev(prev) + self.audio(features[:, None], mel[:, None]) + self.style_proj(style)[:, None]
        cos, sin = rope_cos_sin(position, self.cfg.head_dim, self.cfg.rope_base)
        n_valid = torch.clamp(past_length + 1, max=C)
        valid = torch.arange(C) >= (C - n_valid)
        ks, vs = [], []
        for l, b in enumerate(self.blocks):
            x, pk, pv = b.step(x, cos, sin, past_key[l], past_value[l], valid)
            ks.append(pk)
            vs.append(pv)
        return self.head(self.ln_f(x))[:, 0], torch.stack(ks), torch.stack(vs)


class StepExport(nn.Module):
    def __init__(self, m: PoseGPT):
        super().__init__()
        self.m = m

    def forward(self, code, position, features, mel, style, past_key, past_value, past_length):
        return self.m.step(code, position, features, mel, style, past_key, past_value, past_length)


def empty_cache(cfg: GPTConfig):
    z = torch.zeros(cfg.layers, cfg.heads, cfg.max_context, cfg.head_dim)
    return z, z.clone()


def sample_logits(logits: np.ndarray, temperature: float, top_k: int, rng: np.random.Generator) -> int:
    """Top-k then temperature softmax; top_k 1 (or temperature 0) = greedy argmax (lowest index on ties)."""
    l = np.asarray(logits, np.float64).reshape(-1)
    if top_k == 1 or temperature <= 0:
        return int(np.argmax(l))
    k = min(top_k, l.shape[0]) if top_k > 0 else l.shape[0]
    idx = np.argsort(-l, kind="stable")[:k]
    z = l[idx] / temperature
    p = np.exp(z - z.max())
    p /= p.sum()
    return int(idx[rng.choice(k, p=p)])


@torch.no_grad()
def generate(model: PoseGPT, features: np.ndarray, mel: np.ndarray, style_emb: np.ndarray, temperature=1.0, top_k=50,
             seed=0, return_logits=False):
    """Autoregressive rollout with the rolling cache (the runtime's procedure). features [2 w N, D] and mel
    [2 w N, M] of the utterance (aligned), style_emb [E]. Returns codes [N] (or pose chunks [N, 3w] for regress)."""
    cfg = model.cfg
    model.eval()
    w2 = 2 * cfg.w
    N = features.shape[0] // w2
    f = torch.from_numpy(np.concatenate([np.zeros((w2, features.shape[1]), np.float32), features[: (N - 1) * w2]]))
    m = torch.from_numpy(np.concatenate([np.zeros((w2, mel.shape[1]), np.float32), mel[: (N - 1) * w2]]))
    st = torch.from_numpy(np.asarray(style_emb, np.float32).reshape(1, -1))
    pk, pv = empty_cache(cfg)
    rng = np.random.default_rng(seed)
    out, logits_all = [], []
    if cfg.variant == "regress":
        prev = torch.full((1, 1, 3 * cfg.w), float("nan"))
    else:
        prev = torch.tensor([[cfg.bos_id]])
    plen = 0
    for n in range(N):
        lo, pk, pv = model.step(prev, torch.tensor([n]), f[n * w2:(n + 1) * w2][None], m[n * w2:(n + 1) * w2][None],
                                st, pk, pv, torch.tensor([plen]))
        plen = min(plen + 1, cfg.max_context)
        if cfg.variant == "regress":
            out.append(lo[0].numpy())
            prev = lo[:, None]
        else:
            logits_all.append(lo[0].numpy())
            c = sample_logits(lo[0].numpy(), temperature, top_k, rng)
            out.append(c)
            prev = torch.tensor([[c]])
    out = np.array(out)
    return (out, np.stack(logits_all)) if return_logits else out


# ---------------------------------------------------------------- training

def persona_streams(items, vq, w, personas: list[str]):
    """Concatenate each persona's utterances (sorted by id) into one stream: codes [N], pose chunks [N, 3w]
    (normalized), features/mel shifted by one token ([2w zeros, frames...][: 2 w N] -> windows [N, 2w, .])."""
    by = {}
    for it in items:
        by.setdefault(it["persona"], []).append(it)
    streams = []
    with torch.no_grad():
        for p, its in sorted(by.items()):
            if p not in personas:
                continue
            codes, chunks, fs, ms = [], [], [], []
            for it in sorted(its, key=lambda x: x["id"]):
                x = torch.from_numpy(it["pose"])[None]
                codes.append(vq.quantize(vq.encode(x))[0].numpy())
                pn = ((x[0] - vq.pose_mean) / vq.pose_scale).numpy()
                chunks.append(pn.reshape(-1, 3 * w))
                fs.append(it["features"])
                ms.append(it["mel"])
            f = np.concatenate(fs)
            m = np.concatenate(ms)
            N = f.shape[0] // (2 * w)
            f = np.concatenate([np.zeros((2 * w, f.shape[1]), np.float32), f])[: 2 * w * N]
            m = np.concatenate([np.zeros((2 * w, m.shape[1]), np.float32), m])[: 2 * w * N]
            streams.append({"persona": p, "style": personas.index(p), "codes": np.concatenate(codes).astype(np.int64),
                            "chunks": np.concatenate(chunks).astype(np.float32),
                            "features": f.reshape(N, 2 * w, -1).astype(np.float16), "mel": m.reshape(N, 2 * w, -1)})
    return streams


def make_batch(streams, rng, L, batch, cfg: GPTConfig, starts=None):
    prevs, tgts, fs, ms, st = [], [], [], [], []
    for b in range(batch):
        s = streams[rng.integers(len(streams))] if starts is None else starts[b][0]
        N = s["codes"].shape[0]
        a = rng.integers(0, max(1, N - L + 1)) if starts is None else starts[b][1]
        e = min(a + L, N)
        pad = L - (e - a)
        c = s["codes"][a:e]
        if cfg.variant == "regress":
            ch = s["chunks"]
            prev = np.concatenate([np.full((1, 3 * cfg.w), np.nan, np.float32) if a == 0 else ch[a - 1:a], ch[a:e - 1]])
            tgt = ch[a:e]
            prev = np.concatenate([prev, np.zeros((pad, 3 * cfg.w), np.float32)])
            tgt = np.concatenate([tgt, np.full((pad, 3 * cfg.w), np.nan, np.float32)])
        else:
            prev = np.concatenate([[cfg.bos_id] if a == 0 else s["codes"][a - 1:a], c[:-1]])
            prev = np.concatenate([prev, np.zeros(pad, np.int64)])
            tgt = np.concatenate([c, np.full(pad, -100, np.int64)])
        prevs.append(prev)
        tgts.append(tgt)
        fs.append(np.concatenate([s["features"][a:e].astype(np.float32), np.zeros((pad,) + s["features"].shape[1:], np.float32)]))
        ms.append(np.concatenate([s["mel"][a:e], np.zeros((pad,) + s["mel"].shape[1:], np.float32)]))
        st.append(s["style"])
    return (torch.from_numpy(np.stack(prevs)), torch.from_numpy(np.stack(tgts)), torch.from_numpy(np.stack(fs)),
            torch.from_numpy(np.stack(ms)), torch.tensor(st))


def loss_fn(model, batch):
    prev, tgt, f, m, st = batch
    y = model(prev, f, m, model.style_embedding(st))
    if model.cfg.variant == "regress":
        ok = ~torch.isnan(tgt[..., 0])
        t = torch.nan_to_num(tgt)
        B, N, _ = y.shape
        yy, tt = y.view(B, N, -1, 3), t.view(B, N, -1, 3)
        l1 = ((yy - tt).abs().mean((-1, -2)) * ok).sum() / ok.sum()
        vy = torch.diff(yy.reshape(B, -1, 3), dim=1)
        vt = torch.diff(tt.reshape(B, -1, 3), dim=1)
        okf = ok.repeat_interleave(model.cfg.w, 1)[:, 1:]
        vel = ((vy - vt).abs().mean(-1) * okf).sum() / okf.sum()
        return l1 + 2 * vel, {"l1": l1.item()}
    ce = F.cross_entropy(y.reshape(-1, y.shape[-1]), tgt.reshape(-1), ignore_index=-100)
    acc = ((y.argmax(-1) == tgt) & (tgt >= 0)).sum().float() / (tgt >= 0).sum()
    return ce, {"ce": ce.item(), "acc": acc.item()}


@torch.no_grad()
def val_loss(model, streams, cfg, L=96):
    model.eval()
    tot, n = 0.0, 0
    for s in streams:
        N = s["codes"].shape[0]
        for a in range(0, N, L):
            b = make_batch(streams, None, L, 1, cfg, starts=[(s, a)])
            l, _ = loss_fn(model, b)
            k = min(L, N - a)
            tot += l.item() * k
            n += k
    return tot / n


def persona_descriptor_table(items, personas) -> np.ndarray:
    """[len(personas), 18] float32: per persona (all its `items` pooled) the pose descriptor and mean pose
    (descriptor.py), each column normalised by the median / 1.4826 MAD over the personas."""
    by = {}
    for it in sorted(items, key=lambda x: x["id"]):
        by.setdefault(it["persona"], []).append(it["pose"])
    rows = [np.concatenate(pose_descriptor(by[p])) for p in personas]
    c, s = robust_scale(np.stack(rows))
    return ((np.stack(rows) - c) / s).astype(np.float32)


def load_gpt(path) -> PoseGPT:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    m = PoseGPT(GPTConfig(**ck["cfg"]))
    m.load_state_dict(ck["model"])
    m.eval()
    m.personas = ck.get("personas")
    m.vq_sha = ck.get("vq_sha")
    return m


def train_gpt(train_items, val_items, vq, cfg: GPTConfig, out: Path, steps=4000, batch=16, L=96, lr=1e-3, seed=0,
              time_limit=None, vq_sha=None, wd=0.05):
    torch_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    personas = sorted({it["persona"] for it in train_items})
    cfg.n_styles = len(personas)
    tr = persona_streams(train_items, vq, cfg.w, personas)
    va = persona_streams(val_items, vq, cfg.w, personas)
    mel = np.concatenate([it["mel"] for it in train_items])
    model = PoseGPT(cfg, mel.mean(0), mel.std(0) + 1e-3, vq.pose_mean, vq.pose_scale)
    if cfg.style_input == "descriptor":
        model.style_table.copy_(torch.from_numpy(persona_descriptor_table(train_items, personas)))
    log(f"params {sum(p.numel() for p in model.parameters())}, train streams {len(tr)} "
        f"({sum(s['codes'].shape[0] for s in tr)} tokens), val {len(va)}")
    decay = [p for n, p in model.named_parameters() if p.dim() >= 2]
    nodecay = [p for n, p in model.named_parameters() if p.dim() < 2]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": wd}, {"params": nodecay, "weight_decay": 0.0}],
                            lr=lr, betas=(0.9, 0.98))
    step, best = 0, float("inf")
    ck_path = out / "last.pt"
    if ck_path.exists():
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        step, best = ck["step"], ck.get("best", best)
        log(f"resumed at step {step}")
    rng = np.random.default_rng(seed + step)
    t0 = time.time()
    warm = 200

    def state():
        return {"cfg": asdict(cfg), "model": model.state_dict(), "opt": opt.state_dict(), "step": step, "best": best,
                "personas": personas, "vq_sha": vq_sha, "elapsed": time.time() - t0}

    t_prev = ck["elapsed"] if ck_path.exists() and "elapsed" in ck else 0.0
    t0 -= t_prev
    while step < steps:
        model.train()
        elapsed = time.time() - t0
        prog = min(1.0, max(step / steps, elapsed / time_limit if time_limit else 0.0))  # schedule: steps or time
        for g in opt.param_groups:
            g["lr"] = lr * min(1.0, (step + 1) / warm) * 0.5 * (1 + math.cos(math.pi * prog))
        b = make_batch(tr, rng, L, batch, cfg)
        if cfg.code_dropout > 0 and cfg.variant != "regress":
            prev = b[0]
            hit = (torch.rand(prev.shape) < cfg.code_dropout) & (prev != cfg.bos_id)
            b = (torch.where(hit, torch.randint_like(prev, cfg.codebook_size), prev),) + b[1:]
        loss, info = loss_fn(model, b)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        if step % 50 == 0:
            log(f"step {step} loss {loss.item():.4f} {info} {time.time() - t0:.0f}s")
        stop = bool(time_limit and time.time() - t0 > time_limit)
        if step % 150 == 0 or step == steps or stop:
            v = val_loss(model, va, cfg, L)
            log(f"step {step} val {v:.4f}")
            if v < best:
                best = v
                save_atomic(state(), out / "best.pt")
            save_atomic(state(), ck_path)
        if stop:
            log("time limit")
            break
    return model, best


def train_gpt_on_corpus(corpus, features, vq_path, out, variant="full", steps=4000, d=256, layers=4, heads=4,
                        dropout=0.3, code_dropout=0.15, weight_decay=0.1, seed=0, time_limit=None,
                        style_input="onehot", style_noise=0.0) -> float:
    """train_gpt on the corpus' train split (val for selection) over the VQ checkpoint `vq_path`; returns the best
    validation loss."""
    vq = load_vq(vq_path)
    tr = load_items(corpus, ["train"], vq.cfg.w, features, log=log)
    va = load_items(corpus, ["val"], vq.cfg.w, features, log=log)
    cfg = GPTConfig(codebook_size=vq.cfg.codebook_size, w=vq.cfg.w, variant=variant, d=d, layers=layers,
                    heads=heads, dropout=dropout, code_dropout=code_dropout, style_input=style_input,
                    desc_dim=DIM + 3 if style_input == "descriptor" else 0, style_noise=style_noise)
    _, best = train_gpt(tr, va, vq, cfg, Path(out), steps=steps, seed=seed, time_limit=time_limit,
                        vq_sha=sha256_file(vq_path), wd=weight_decay)
    log(f"best val {best:.4f}")
    return best
