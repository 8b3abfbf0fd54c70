"""Pre-training on neutral personas (Alg. 1, step 1) and MoLoRA adaptation on a reference clip (step 2)."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from . import molora
from ..arkit import INDEX as ARKIT_INDEX
from .model import ExpressionAdapter, ExpressionConfig, count_params
from .profile import read_profile, write_profile


JAW, CLOSE = ARKIT_INDEX["jawOpen"], ARKIT_INDEX["mouthClose"]
# Channels that seal the lips on p/b/m in the corpus (mouthClose makes up jawOpen, press/roll add the squeeze).
LIP_CLOSING = [ARKIT_INDEX[n] for n in ("mouthClose", "mouthPressLeft", "mouthPressRight", "mouthRollLower",
                                        "mouthRollUpper")]


def expression_loss(pred, target, vel_weight=1.0, bilabial=None, lip_weight=0.0, bilabial_weight=20.0, vowel=None,
                    vowel_weight=0.0):
    """L1 + L2 on the weights plus L1 + L2 on their frame-to-frame velocity.

    lip_weight > 0 adds the lip term (v1.1): L1 + L2 of the lip gap (jawOpen - mouthClose, pred vs truth) on every
    frame, each frame weighted 1 + bilabial_weight * [frame inside a p/b/m] (normalised by the weight sum), plus
    L1 + L2 of the lip-closing weights (LIP_CLOSING) on the p/b/m frames. `bilabial`: bool [B, T] from the corpus
    phone timings. Why: the closure lasts 1-3 frames (~5 % of frames) and lives in the *difference* of two
    channels; averaged L1 over 52 channels gives it almost no weight and L1's median solution keeps the sparse
    mouthClose / mouthPress at ~0 (measured on v1.0.0: predicted mouthClose 0.009 on p/b/m frames, truth 0.138).

    vowel_weight > 0 adds the vowel-opening term (2.1.0): L1 + L2 of how far the predicted lip gap falls *short* of
    the true one, on the frames inside a vowel (`vowel`: bool [B, T]), normalised by their count. One-sided: a
    mouth too open on a vowel costs only through the terms above. Why: on recorded speech 2.0.0 closed the lips on
    12-15 % of vowel-interior frames (expression/vowels.py), mostly IY, UW, OW, against 1.5 % in the tracks."""
    l1 = F.l1_loss(pred, target)
    l2 = F.mse_loss(pred, target)
    dp, dt = pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1]
    vel = F.l1_loss(dp, dt) + F.mse_loss(dp, dt)
    loss = l1 + l2 + vel_weight * vel
    parts = {"l1": l1.item(), "l2": l2.item(), "vel": vel.item()}
    if lip_weight > 0 and bilabial is not None:
        b = bilabial.to(pred.dtype)
        e = (pred[..., JAW] - pred[..., CLOSE]) - (target[..., JAW] - target[..., CLOSE])
        w = 1.0 + bilabial_weight * b
        gap = ((e.abs() + e ** 2) * w).sum() / w.sum()
        nb = b.sum().clamp(min=1.0)
        ec = pred[..., LIP_CLOSING] - target[..., LIP_CLOSING]
        close = ((ec.abs() + ec ** 2).mean(-1) * b).sum() / nb
        lip = gap + close
        loss = loss + lip_weight * lip
        parts["lip"] = lip.item()
    if vowel_weight > 0 and vowel is not None:
        v = vowel.to(pred.dtype)
        short = F.relu((target[..., JAW] - target[..., CLOSE]) - (pred[..., JAW] - pred[..., CLOSE]))
        vt = ((short + short ** 2) * v).sum() / v.sum().clamp(min=1.0)
        loss = loss + vowel_weight * vt
        parts["vowel"] = vt.item()
    return loss, parts


# ---- checkpoints (tensors + JSON-able dicts only: loadable with weights_only=True) ----------------------------

def save_checkpoint(path: Path, model, opt=None, step=0, extra=None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    obj = {"config": model.cfg.to_json(), "model": model.state_dict(), "step": step,
           "extra": json.dumps(extra or {})}
    if opt is not None:
        obj["opt"] = opt.state_dict()
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


WEIGHTS_ROLE = "expression_weights"


def save_weights(path: Path | str, model, step: int, extra: dict | None = None) -> None:
    """The pre-trained weights in the project's container (no pickle): what `adapt` starts from. Shipped as
    models/expression.weights.amdb next to the ONNX export of the same weights."""
    tensors = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
    write_profile(path, tensors, {"role": WEIGHTS_ROLE, "config": model.cfg.to_json(), "step": int(step),
                                  "extra": json.dumps(extra or {})})


def load_checkpoint(path: Path | str):
    """A training checkpoint (.pt, tensors only, weights_only) or a weights container (.amdb, save_weights)."""
    if str(path).endswith(".amdb"):
        tensors, meta = read_profile(path)
        if meta.get("role") != WEIGHTS_ROLE:
            raise ValueError(f"{path}: role {meta.get('role')!r}, expected {WEIGHTS_ROLE}")
        model = ExpressionAdapter(ExpressionConfig.from_json(meta["config"]))
        model.load_state_dict({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in tensors.items()})
        return model, {"config": meta["config"], "step": int(meta["step"]), "extra": meta.get("extra", "{}")}
    obj = torch.load(path, map_location="cpu", weights_only=True)
    model = ExpressionAdapter(ExpressionConfig.from_json(obj["config"]))
    model.load_state_dict(obj["model"])
    return model, obj


# ---- batches ----------------------------------------------------------------------------------------------------

class Sampler:
    """Random crops of `crop` output frames; the style/identity reference is the target crop itself (Alg. 1) with
    probability 1 - p_other, else a random crop of another utterance of the same persona."""

    def __init__(self, items, crop, rng, p_other=0.5, ref_frames=(50, 150), bilabial=None, vowel=None):
        self.bilabial = bilabial  # bool per phone id (None: masks are all False)
        self.vowel = vowel  # bool per phone id (None: vowel masks are all False)
        self.items = [it for it in items if len(it["expression"]) >= crop]
        if not self.items:
            raise ValueError(f"no utterance has >= {crop} frames")
        self.crop, self.rng, self.p_other, self.ref_frames = crop, rng, p_other, ref_frames
        self.by_persona: dict[str, list[int]] = {}
        for i, it in enumerate(items):
            self.by_persona.setdefault(it["persona"], []).append(i)
        self.all = items

    def batch(self, n):
        rng, c = self.rng, self.crop
        feats, tgts, refs, masks, vmasks = [], [], [], [], []
        lref = int(rng.integers(self.ref_frames[0], self.ref_frames[1] + 1))
        for _ in range(n):
            it = self.items[int(rng.integers(len(self.items)))]
            s = int(rng.integers(0, len(it["expression"]) - c + 1))
            var = it.get("feature_variants")
            src = it["features"] if not var else var[int(rng.integers(len(var)))]
            feats.append(src[2 * s: 2 * (s + c)])
            tgts.append(it["expression"][s: s + c])
            fp = it["frame_phone"][s: s + c]
            masks.append(self.bilabial[fp] if self.bilabial is not None else np.zeros(c, bool))
            vmasks.append(self.vowel[fp] if self.vowel is not None else np.zeros(c, bool))
            if rng.random() < self.p_other:
                cand = self.by_persona[it["persona"]]
                other = self.all[cand[int(rng.integers(len(cand)))]]["expression"]
            else:
                other = it["expression"][s: s + c]
            refs.append(crop_or_tile(other, lref, rng))
        self.last_mask = torch.from_numpy(np.stack(masks))
        self.last_vowel = torch.from_numpy(np.stack(vmasks))
        return (torch.from_numpy(np.stack(feats)), torch.from_numpy(np.stack(tgts)),
                torch.from_numpy(np.stack(refs)))


def crop_or_tile(x, n, rng):
    if len(x) >= n:
        s = int(rng.integers(0, len(x) - n + 1))
        return x[s: s + n]
    reps = int(math.ceil(n / len(x)))
    return np.concatenate([x] * reps)[:n]


@torch.no_grad()
def evaluate_items(model, items, reference=None):
    """Mean L1 over utterances (full sequences). reference: None = each utterance's own track."""
    model.eval()
    tot, n = 0.0, 0
    for it in items:
        f = torch.from_numpy(it["features"])[None]
        ref = torch.from_numpy(it["expression"] if reference is None else reference)[None]
        y = model(f, ref, ref)[0].numpy()
        tot += float(np.abs(y - it["expression"]).sum())
        n += y.size
    model.train()
    return tot / max(n, 1)


@torch.no_grad()
def set_reference_points(model, items, log=print):
    """identity_ref / style_ref := the mean vectors over the training utterances (the exported inputs' zeros)."""
    model.eval()
    ids, sts = [], []
    for it in items[:400]:
        t = torch.from_numpy(it["expression"])[None]
        i, s = model.encode_reference(t, t)
        ids.append(i[0]); sts.append(s[0])
    model.identity_ref.copy_(torch.stack(ids).mean(0))
    model.style_ref.copy_(torch.stack(sts).mean(0))
    model.train()
    log(f"reference points from {len(ids)} utterances")


@torch.no_grad()
def val_closure(model, items, bilabial, gap=0.05):
    """Closure rate (predicted lip gap < `gap`) on the p/b/m frames of `items`, own-track references."""
    model.eval()
    hit = n = 0
    for it in items:
        t = torch.from_numpy(it["expression"])[None]
        y = model(torch.from_numpy(it["features"])[None], t, t)[0].numpy()
        b = bilabial[it["frame_phone"]]
        g = np.maximum(y[b, JAW] - y[b, CLOSE], 0.0)
        hit += int((g < gap).sum()); n += int(b.sum())
    model.train()
    return hit / max(n, 1)


def pretrain(train_items, val_items, out_dir: Path, cfg: ExpressionConfig, steps=3000, batch=16, crop=64,
             lr=1e-3, seed=0, ckpt_every_s=180.0, time_limit_s=None, log=print, extra=None, bilabial=None,
             lip_weight=0.0, bilabial_weight=20.0, time_schedule=False, init=None, vowel=None, vowel_weight=0.0):
    """time_schedule: the cosine decay follows max(step / steps, elapsed / time_limit_s), so a time-limited run
    still ends with a decayed learning rate. init: a checkpoint or weights file (load_checkpoint) whose weights
    start a new run (step 0, fresh optimizer and schedule; its config must equal `cfg`), e.g. fine-tuning on a new
    encoder's features. Ignored when `out_dir` already has a last.pt (that run resumes)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = ExpressionAdapter(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
    step, best = 0, float("inf")
    last = out_dir / "last.pt"
    elapsed0 = 0.0
    if init is not None and not last.exists():
        src, _ = load_checkpoint(init)
        if src.cfg != cfg:
            raise ValueError(f"{init}: config {src.cfg} differs from the run's {cfg}")
        model.load_state_dict(src.state_dict())
        opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
        log(f"initialised from {init} (weights only: step 0, fresh optimizer)")
    if last.exists():
        model, obj = load_checkpoint(last)
        opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
        opt.load_state_dict(obj["opt"])
        step = int(obj["step"])
        ex = json.loads(obj["extra"])
        best = ex.get("best_val_l1", best)
        elapsed0 = ex.get("train_seconds", 0.0)
        rng = np.random.default_rng(seed + step)
        log(f"resumed from {last} at step {step}")
    log(f"model: {count_params(model)} parameters, receptive field {cfg.receptive_field()} frames; "
        f"{len(train_items)} train / {len(val_items)} val utterances")
    sampler = Sampler(train_items, crop, rng, bilabial=bilabial, vowel=vowel)
    warm = min(200, steps // 10 + 1)
    t0, t_ck = time.time(), time.time()

    def progress(s):
        p = min(s, steps) / steps
        if time_schedule and time_limit_s:
            p = max(p, min(1.0, (elapsed0 + time.time() - t0) / time_limit_s))
        return p

    sched = lambda s: min(1.0, (s + 1) / warm) * 0.5 * (1 + math.cos(math.pi * progress(s)))
    hist = []
    last_closure = [None]
    model.train()

    def ckpt(tag_best=False):
        ex = dict(extra or {}, best_val_l1=best, train_seconds=elapsed0 + time.time() - t0,
                  steps=steps, batch=batch, crop=crop, lr=lr, seed=seed, lip_weight=lip_weight,
                  bilabial_weight=bilabial_weight, vowel_weight=vowel_weight, time_schedule=time_schedule,
                  time_limit_s=time_limit_s,
                  last_val_closure=last_closure[0])
        save_checkpoint(last, model, opt, step, ex)
        if tag_best:
            save_checkpoint(out_dir / "best.pt", model, None, step, ex)

    while step < steps:
        for g in opt.param_groups:
            g["lr"] = lr * sched(step)
        f, y, r = sampler.batch(batch)
        pred = model(f, r, r)
        loss, parts = expression_loss(pred, y, bilabial=sampler.last_mask, lip_weight=lip_weight,
                                      bilabial_weight=bilabial_weight, vowel=sampler.last_vowel,
                                      vowel_weight=vowel_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        hist.append(parts)
        if step % 25 == 0:
            m = {k: float(np.mean([h[k] for h in hist])) for k in hist[0]}
            hist = []
            el = elapsed0 + time.time() - t0
            lip = f" lip {m['lip']:.4f}" if "lip" in m else ""
            lip += f" vowel {m['vowel']:.4f}" if "vowel" in m else ""
            log(f"step {step}/{steps} l1 {m['l1']:.4f} l2 {m['l2']:.4f} vel {m['vel']:.4f}{lip} "
                f"lr {lr * sched(step):.2e} {el:.0f} s")
        done = step >= steps or (time_limit_s is not None and elapsed0 + time.time() - t0 > time_limit_s)
        if step % 200 == 0 or done or time.time() - t_ck > ckpt_every_s:
            v = evaluate_items(model, val_items) if val_items else float("nan")
            if bilabial is not None and val_items:
                last_closure[0] = val_closure(model, val_items, bilabial)
            is_best = v < best
            best = min(best, v)
            set_reference_points(model, train_items, log=lambda *_: None)
            ckpt(is_best)
            cl = f", val closure p/b/m {last_closure[0]:.3f}" if last_closure[0] is not None else ""
            log(f"eval step {step}: val l1 {v:.4f}{cl}{' (best)' if is_best else ''}; checkpoint")
            t_ck = time.time()
        if done:
            break
    return model


def sealed_mask(track: torch.Tensor) -> torch.Tensor:
    """Frames of a face track [..., T, 52] where the lips are actively sealed (mouthClose makes up jawOpen, and
    is not just the closed rest face): the adaptation's stand-in for p/b/m frames when there are no phone timings
    (a LiveLink recording)."""
    jaw, close = track[..., JAW], track[..., CLOSE]
    return (jaw - close <= 0.02) & (close >= 0.03)


def adapt(base: ExpressionAdapter, clips, mode="molora", ranks=molora.DEFAULT_RANKS, rank=8, steps=200,
          lr=None, crop=48, batch=8, seed=0, time_limit_s=110.0, log=print, lip_weight=1.0, bilabial_weight=20.0,
          skip=(), init_a=None, crop_starts=None, dropout=True, step_log=None):
    """Alg. 1 step 2: trains only the low-rank branches (or every weight: mode=full) on the reference clips
    [(features [2T, D], track [T, 52]), ...]. The style and identity references are the whole reference track.
    lip_weight > 0: the lip term of expression_loss on the frames where the reference track seals the lips
    (sealed_mask), so adaptation keeps the p/b/m closure. Returns (model with branches, reference track, report).

    Deterministic replay (the Rust adapter's golden test, golden.py; the defaults change nothing): `init_a`
    {layer: [A0, A1, ..]} sets the branches' initial A; `crop_starts` [[start per batch item] per step] replaces
    the random crops (one clip only); `dropout=False` runs the steps without dropout; `step_log` (a list) gets
    each step's loss parts plus `loss`, the total."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = base
    params = molora.setup_adaptation(model, mode, ranks=ranks, rank=rank, skip=skip)
    if init_a is not None:
        with torch.no_grad():
            for name, m in molora.adaptable_layers(model):
                for i, a in enumerate(init_a.get(name, [])):
                    m.lora_A[i].copy_(torch.from_numpy(np.asarray(a, np.float32)))
    lr = lr if lr is not None else (1e-4 if mode == "full" else 2e-3)
    opt = torch.optim.Adam(params, lr=lr)
    ref = np.concatenate([c[1] for c in clips])
    ref_t = torch.from_numpy(ref)[None]
    crop = min(crop, min(len(c[1]) for c in clips))
    n_train = sum(p.numel() for p in params)
    log(f"adapt ({mode}): {n_train} trainable parameters, reference {len(ref)} frames ({len(ref) / 25:.1f} s)")
    t0 = time.time()
    model.train(dropout)
    losses = []
    step = 0
    for step in range(1, steps + 1):
        fs, ys = [], []
        for k in range(batch):
            if crop_starts is not None:
                (f, y), s = clips[0], int(crop_starts[step - 1][k])
            else:
                f, y = clips[int(rng.integers(len(clips)))]
                s = int(rng.integers(0, len(y) - crop + 1))
            fs.append(f[2 * s: 2 * (s + crop)]); ys.append(y[s: s + crop])
        f, y = torch.from_numpy(np.stack(fs)), torch.from_numpy(np.stack(ys))
        r = ref_t.expand(batch, -1, -1)
        loss, parts = expression_loss(model(f, r, r), y, bilabial=sealed_mask(y), lip_weight=lip_weight,
                                      bilabial_weight=bilabial_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(parts["l1"])
        if step_log is not None:
            step_log.append(dict(parts, loss=loss.item()))
        if step % 25 == 0:
            log(f"adapt step {step}/{steps} l1 {np.mean(losses[-25:]):.4f} {time.time() - t0:.1f} s")
        if time.time() - t0 > time_limit_s:
            log(f"adapt: time limit {time_limit_s:.0f} s reached at step {step}")
            break
    model.eval()
    report = {"mode": mode, "ranks": list(ranks) if mode == "molora" else ([rank] if mode == "lora" else []),
              "trainable_parameters": n_train, "steps": step, "seconds": round(time.time() - t0, 1),
              "final_l1": float(np.mean(losses[-25:])), "reference_frames": len(ref), "lr": lr,
              "lip_weight": lip_weight, "skip": list(skip)}
    return model, ref, report
