"""Head-pose VQ-VAE (AdaMesh Sec. 3.2, Table 4 shape, smaller): pitch/yaw/roll degrees at 25 fps, w frames per code.

Encoder (not causal; used for the style matrix): conv k3 -> log2(w) x [conv k4 stride 2] -> conv k3 -> dz latents
per w frames. EMA codebook (K codes of width dz, decay 0.99) with straight-through gradients and dead-code restarts.
Decoder, CAUSAL IN CODES: code embedding -> 2 causal convs k4 over codes -> repeat each code w times + a learned
phase embedding -> 2 causal convs k4 over frames -> 3 angles. Frames of code n depend only on codes
[n - context_codes, n], context_codes = 2 (k - 1) + ceil(2 (k - 1) / w) (8 for k = 4, w = 4): decoding the window
of the last context_codes + 1 codes and keeping the last w frames equals the full-sequence decode exactly.
Loss: L1 + a_vel L1(velocity) + a_acc L1(acceleration) (on normalized angles) + beta commitment.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn as nn
import torch.nn.functional as F

from onnx import numpy_helper

from ..common import log, ort_session, save_atomic, torch_threads


@dataclass
class VQConfig:
    w: int = 4
    dz: int = 32
    codebook_size: int = 256
    channels: int = 128
    kernel: int = 4
    decay: float = 0.99
    beta: float = 0.25
    a_vel: float = 2.0
    a_acc: float = 2.0

    def context_codes(self) -> int:
        k = self.kernel
        return 2 * (k - 1) + math.ceil(2 * (k - 1) / self.w)


class CausalConv(nn.Conv1d):
    def __init__(self, cin, cout, k):
        super().__init__(cin, cout, k)
        self.left = k - 1

    def forward(self, x):  # [B, C, T]
        return super().forward(F.pad(x, (self.left, 0)))


class PoseVQ(nn.Module):
    def __init__(self, cfg: VQConfig, pose_mean=None, pose_scale=None):
        super().__init__()
        self.cfg = cfg
        c, k = cfg.channels, cfg.kernel
        self.register_buffer("pose_mean", torch.zeros(3) if pose_mean is None else torch.as_tensor(pose_mean).float())
        self.register_buffer("pose_scale", torch.ones(3) if pose_scale is None else torch.as_tensor(pose_scale).float())
        layers = [nn.Conv1d(3, c, 3, padding=1), nn.ReLU()]
        for _ in range(int(round(math.log2(cfg.w)))):
            layers += [nn.Conv1d(c, c, k, stride=2, padding=1), nn.ReLU()]
        layers += [nn.Conv1d(c, cfg.dz, 3, padding=1)]
        self.enc = nn.Sequential(*layers)
        K = cfg.codebook_size
        self.register_buffer("embed", torch.randn(K, cfg.dz) * 0.1)
        self.register_buffer("cluster_size", torch.ones(K))
        self.register_buffer("embed_avg", self.embed.clone())
        self.dec_code = nn.Sequential(CausalConv(cfg.dz, c, k), nn.ReLU(), CausalConv(c, c, k), nn.ReLU())
        self.phase = nn.Parameter(torch.zeros(cfg.w, c))
        self.dec_frame = nn.Sequential(CausalConv(c, c, k), nn.ReLU(), CausalConv(c, 3, k))

    # pose [B, T, 3] degrees -> latents [B, T / w, dz]
    def encode(self, pose):
        x = (pose - self.pose_mean) / self.pose_scale
        return self.enc(x.transpose(1, 2)).transpose(1, 2)

    def quantize(self, z):
        flat = z.reshape(-1, z.shape[-1])
        d = (flat.pow(2).sum(1, keepdim=True) - 2 * flat @ self.embed.t() + self.embed.pow(2).sum(1)[None])
        idx = d.argmin(1)
        return idx.view(z.shape[:-1])

    def decode_latent(self, zq):  # [B, N, dz] -> [B, N w, 3] degrees
        h = self.dec_code(zq.transpose(1, 2))  # [B, C, N]
        B, C, N = h.shape
        h = h.repeat_interleave(self.cfg.w, dim=2) + self.phase.t().repeat(1, N)[None]
        y = self.dec_frame(h).transpose(1, 2)
        return y * self.pose_scale + self.pose_mean

    def decode(self, codes):  # int64 [B, N]
        return self.decode_latent(F.embedding(codes, self.embed))

    def forward(self, pose):
        z = self.encode(pose)
        idx = self.quantize(z)
        zq = F.embedding(idx, self.embed)
        if self.training:
            self._ema_update(z.detach(), idx)
        commit = F.mse_loss(z, zq.detach())
        zst = z + (zq - z).detach()
        return self.decode_latent(zst), idx, commit, z

    @torch.no_grad()
    def _ema_update(self, z, idx):
        K = self.cfg.codebook_size
        flat = z.reshape(-1, z.shape[-1])
        oh = F.one_hot(idx.reshape(-1), K).type(flat.dtype)
        d = self.cfg.decay
        self.cluster_size.mul_(d).add_(oh.sum(0), alpha=1 - d)
        self.embed_avg.mul_(d).add_(oh.t() @ flat, alpha=1 - d)
        n = self.cluster_size.sum()
        cs = (self.cluster_size + 1e-5) / (n + K * 1e-5) * n
        self.embed.copy_(self.embed_avg / cs[:, None])

    @torch.no_grad()
    def restart_dead(self, usage, z, min_usage=1):
        dead = (usage < min_usage).nonzero().flatten()
        if len(dead) == 0:
            return 0
        flat = z.reshape(-1, z.shape[-1])
        pick = flat[torch.randint(0, flat.shape[0], (len(dead),))]
        self.embed[dead] = pick
        self.embed_avg[dead] = pick
        self.cluster_size[dead] = 1.0
        return len(dead)


def rec_loss(y, x, cfg: VQConfig, scale):
    y, x = y / scale, x / scale
    l1 = (y - x).abs().mean()
    vel = ((y[:, 1:] - y[:, :-1]) - (x[:, 1:] - x[:, :-1])).abs().mean()
    acc = ((y[:, 2:] - 2 * y[:, 1:-1] + y[:, :-2]) - (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2])).abs().mean()
    return l1 + cfg.a_vel * vel + cfg.a_acc * acc, (l1, vel, acc)


def load_vq(path) -> PoseVQ:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    m = PoseVQ(VQConfig(**ck["cfg"]))
    m.load_state_dict(ck["model"])
    m.eval()
    return m


def vq_from_onnx(encoder_onnx, decoder_onnx) -> PoseVQ:
    """The PoseVQ whose encode/decode are the shipped ONNX graphs: config from the metadata, weights from the
    initializers (they keep the state-dict names under `vq.`; the phase embedding is folded to its transpose).
    For retraining what depends on a shipped VQ (Pose GPT on a new speech encoder) when its checkpoint is gone.
    Training-only EMA buffers (cluster_size, embed_avg) are not in the graphs: set to ones / embed."""
    enc, dec = onnx.load(str(encoder_onnx)), onnx.load(str(decoder_onnx))
    meta = {p.key: p.value for p in dec.metadata_props}
    cfg = VQConfig(w=int(meta["frames_per_code"]), dz=int(meta["latent_dim"]), codebook_size=int(meta["codebook_size"]),
                   kernel=int(meta["kernel"]))
    inits = {}
    for g in (enc.graph, dec.graph):
        for t in g.initializer:
            inits[t.name] = numpy_helper.to_array(t)
    cfg.channels = int(inits["vq.enc.0.weight"].shape[0])
    m = PoseVQ(cfg)
    sd = m.state_dict()
    new = {}
    for k in sd:
        if f"vq.{k}" in inits:
            new[k] = torch.from_numpy(np.array(inits[f"vq.{k}"]))
    want_phase = tuple(sd["phase"].t().shape)
    folded = [v for k, v in inits.items() if not k.startswith("vq.") and tuple(v.shape) == want_phase]
    if len(folded) != 1:
        raise ValueError(f"{decoder_onnx}: expected one folded phase embedding {want_phase}, found {len(folded)}")
    new["phase"] = torch.from_numpy(np.array(folded[0]).T.copy())
    new["cluster_size"] = torch.ones(cfg.codebook_size)
    new["embed_avg"] = new["embed"].clone()
    missing = [k for k in sd if k not in new]
    if missing:
        raise ValueError(f"{encoder_onnx}/{decoder_onnx}: no initializer for {missing}")
    m.load_state_dict(new)
    return m.eval()


def recover_vq_checkpoint(encoder_onnx, decoder_onnx, out) -> dict:
    """Writes the VQ recovered from the shipped graphs (vq_from_onnx) as a checkpoint at `out` (`load_vq` format)
    and checks it against the graphs with onnxruntime: latents of random poses and the decode of random codes."""
    m = vq_from_onnx(encoder_onnx, decoder_onnx)
    rng = np.random.default_rng(0)
    pose = (rng.standard_normal((1, 64 * m.cfg.w, 3)) * 8).astype(np.float32)
    codes = rng.integers(0, m.cfg.codebook_size, (1, 40)).astype(np.int64)
    se, sd = ort_session(encoder_onnx), ort_session(decoder_onnx)
    with torch.no_grad():
        de = float(np.abs(m.encode(torch.from_numpy(pose)).numpy() - se.run(None, {"pose": pose})[0]).max())
        dd = float(np.abs(m.decode(torch.from_numpy(codes)).numpy() - sd.run(None, {"codes": codes})[0]).max())
    if max(de, dd) > 1e-4:
        raise ValueError(f"recovered VQ differs from the graphs: encoder {de:.2e}, decoder {dd:.2e}")
    meta = {p.key: p.value for p in onnx.load(str(decoder_onnx)).metadata_props}
    state = {"cfg": asdict(m.cfg), "model": m.state_dict(), "opt": None, "step": 0,
             "val": {"recovered_from": [str(encoder_onnx), str(decoder_onnx)],
                     "vq_checkpoint_sha256_of_original": meta.get("vq_checkpoint_sha256")}}
    save_atomic(state, Path(out))
    return {"out": str(out), "encoder_max_abs_diff": de, "decoder_max_abs_diff": dd, "cfg": asdict(m.cfg)}


@torch.no_grad()
def evaluate_vq(model: PoseVQ, items) -> dict:
    model.eval()
    errs, n, used, vel = [], 0, [], []
    for it in items:
        x = torch.from_numpy(it["pose"])[None]
        z = model.encode(x)
        idx = model.quantize(z)
        y = model.decode(idx)
        errs.append((y - x).abs().sum().item())
        vel.append(((y[:, 1:] - y[:, :-1]) - (x[:, 1:] - x[:, :-1])).abs().sum().item())
        n += x.numel()
        used.append(idx.flatten().numpy())
    u = np.concatenate(used)
    p = np.bincount(u, minlength=model.cfg.codebook_size) / len(u)
    nz = p[p > 0]
    return {"l1_deg": sum(errs) / n, "vel_l1_deg": sum(vel) / n, "codes_used": int((p > 0).sum()),
            "perplexity": float(np.exp(-(nz * np.log(nz)).sum()))}


def train_vq(items, val_items, cfg: VQConfig, out: Path, steps=3000, batch=128, crop=64, lr=2e-3, seed=0,
             time_limit=None):
    torch_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    allp = np.concatenate([it["pose"] for it in items])
    model = PoseVQ(cfg, allp.mean(0), allp.std(0))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    step = 0
    ck_path = out / "last.pt"
    if ck_path.exists():
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        step = ck["step"]
        rng = np.random.default_rng(seed + step)
        log(f"resumed at step {step}")
    items = [it for it in items if it["pose"].shape[0] >= crop]
    usage = torch.zeros(cfg.codebook_size)
    t0 = time.time()
    best = float("inf")
    while step < steps:
        ix = rng.integers(0, len(items), batch)
        xs = []
        for i in ix:
            p = items[i]["pose"]
            s = rng.integers(0, p.shape[0] - crop + 1)
            xs.append(p[s:s + crop])
        x = torch.from_numpy(np.stack(xs))
        for g in opt.param_groups:
            g["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))
        model.train()
        y, idx, commit, z = model(x)
        loss, (l1, vel, acc) = rec_loss(y, x, cfg, model.pose_scale)
        loss = loss + cfg.beta * commit
        opt.zero_grad()
        loss.backward()
        opt.step()
        usage += torch.bincount(idx.flatten(), minlength=cfg.codebook_size).float()
        step += 1
        if step % 100 == 0 and step < 0.8 * steps:
            nd = model.restart_dead(usage, z.detach())
            usage.zero_()
            if nd:
                log(f"step {step}: restarted {nd} dead codes")
        if step % 100 == 0:
            log(f"step {step} loss {loss.item():.4f} l1 {l1.item():.4f} vel {vel.item():.4f} acc {acc.item():.4f} "
                f"commit {commit.item():.4f} {time.time() - t0:.0f}s")
        if step % 500 == 0 or step == steps:
            ev = evaluate_vq(model, val_items)
            log(f"step {step} val {ev}")
            state = {"cfg": asdict(cfg), "model": model.state_dict(), "opt": opt.state_dict(), "step": step,
                     "val": ev}
            save_atomic(state, ck_path)
            if ev["l1_deg"] < best:
                best = ev["l1_deg"]
                save_atomic(state, out / "best.pt")
        if time_limit and time.time() - t0 > time_limit:
            log("time limit")
            break
    ev = evaluate_vq(model, val_items)
    state = {"cfg": asdict(cfg), "model": model.state_dict(), "opt": opt.state_dict(), "step": step, "val": ev}
    save_atomic(state, ck_path)
    if ev["l1_deg"] <= best:
        save_atomic(state, out / "best.pt")
    return model, ev
