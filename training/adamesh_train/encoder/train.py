"""Training: frame-level phone classification (50 Hz labels from the exact phone timings) of the streaming HuBERT,
on augmented random crops; checkpoint-resumable (data/checkpoints/encoder/last.pt every few minutes, best.pt on
the val split)."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..corpus.phones import PHONES
from .data import AugConfig, SIL_ID, batch, load_corpus
from .model import EncoderConfig, StreamingHubert


def log(msg: str, fh=None):
    line = time.strftime("%H:%M:%S ") + msg
    print(line, flush=True)
    if fh is not None:
        fh.write(line + "\n")
        fh.flush()


@torch.no_grad()
def evaluate(model: StreamingHubert, utts, max_utts: int = 0) -> dict:
    """Frame phone accuracy over whole utterances (the band mask makes this equal to streamed inference)."""
    model.eval()
    correct = total = correct_sp = total_sp = 0
    nll = 0.0
    for u in utts[: max_utts or None]:
        y = torch.from_numpy(u.frame_labels())
        if len(y) == 0:
            continue
        logits = model.phone_head(model(torch.from_numpy(u.audio)[None]))[0]
        pred = logits.argmax(-1)
        nll += float(F.cross_entropy(logits, y, reduction="sum"))
        correct += int((pred == y).sum())
        total += len(y)
        sp = y != SIL_ID
        correct_sp += int((pred[sp] == y[sp]).sum())
        total_sp += int(sp.sum())
    return {"frame_acc": correct / max(1, total), "frame_acc_speech": correct_sp / max(1, total_sp),
            "nll": nll / max(1, total), "frames": total, "utterances": min(len(utts), max_utts or len(utts))}


def lr_at(step: int, base: float, warmup: int, total: int, time_frac: float = 0.0) -> float:
    """Linear warm-up, then cosine to 5 % of `base`; progress is the larger of the step and the wall-time fraction
    (so a run stopped by --max-minutes still ends annealed)."""
    if step < warmup:
        return base * (step + 1) / warmup
    p = min(1.0, max((step - warmup) / max(1, total - warmup), time_frac))
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * p)))


def save(path: Path, **state):
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def train(corpus, ckpt_dir: Path, steps: int, batch_size: int, crop_s: float, lr: float, seed: int,
          threads: int, cfg: EncoderConfig, ckpt_minutes: float = 4.0, eval_every: int = 250,
          max_minutes: float = 0.0, real_weight: float = 2.0, aug: AugConfig | None = None,
          reload_minutes: float = 0.0) -> Path:
    torch.set_num_threads(threads)
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    fh = open(ckpt_dir / "train_log.txt", "a")
    aug = aug or AugConfig()
    t_load = time.time()
    corpora = [Path(c) for c in (corpus if isinstance(corpus, (list, tuple)) else [corpus])]
    train_u, seen_ids = [], set()

    def load_more():
        new = []
        for c in corpora:
            for u in load_corpus(c, ("train",), skip=seen_ids):
                seen_ids.add((str(c), u.id))
                new.append(u)
        train_u.extend(new)
        w = np.array([len(u.audio) * (real_weight if u.voice == "allison" else 1.0) for u in train_u], np.float64)
        return len(new), w / w.sum(), sum(len(u.audio) for u in train_u) / 16000 / 3600

    _, w, hours = load_more()
    # model selection on the first corpus' val split (a fixed set, also while a growing corpus is being made)
    val_u = load_corpus(corpora[0], ("val",))
    corpus = ",".join(map(str, corpora))
    if not train_u:
        raise SystemExit(f"no training utterances in {corpus}")
    log(f"data: {corpus}: {len(train_u)} train utterances ({hours:.3f} h, "
        f"{sum(u.voice == 'allison' for u in train_u)} real), {len(val_u)} val, loaded in {time.time() - t_load:.1f} s",
        fh)
    t_reload = time.time()

    last = ckpt_dir / "last.pt"
    torch.manual_seed(seed)
    model = StreamingHubert(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01, betas=(0.9, 0.98))
    step, best, seen_s, train_s, wall_s = 0, -1.0, 0.0, 0.0, 0.0
    rng = np.random.default_rng(seed)
    if last.exists():
        st = torch.load(last, map_location="cpu", weights_only=False)
        if EncoderConfig.from_json(st["cfg"]) != cfg:
            log(f"note: resuming with the checkpoint's config {st['cfg']} (command-line sizes ignored)", fh)
            cfg = EncoderConfig.from_json(st["cfg"])
            model = StreamingHubert(cfg)
            opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01, betas=(0.9, 0.98))
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["opt"])
        step, best, seen_s, train_s = st["step"], st["best"], st["seen_s"], st.get("train_s", 0.0)
        wall_s = st.get("wall_s", 0.0)
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        log(f"resumed from {last} at step {step} (best val {best:.4f}, {seen_s / 3600:.2f} h of audio seen)", fh)
    crop = int(crop_s * 16000)
    t_ck = time.time()
    t_start = time.time()
    epoch_s = hours * 3600
    run_loss, run_acc, run_n = 0.0, 0.0, 0

    def checkpoint(path):
        save(path, model=model.state_dict(), opt=opt.state_dict(), step=step, best=best, seen_s=seen_s,
             train_s=train_s, wall_s=wall_s + time.time() - t_start, rng=rng.bit_generator.state, torch_rng=torch.get_rng_state(), cfg=cfg.to_json(),
             phones=list(PHONES), corpus=str(corpus), seed=seed)

    while step < steps:
        if reload_minutes and time.time() - t_reload > reload_minutes * 60:
            n_new, w, hours = load_more()
            epoch_s = hours * 3600
            t_reload = time.time()
            log(f"data: +{n_new} utterances, now {len(train_u)} ({hours:.3f} h, "
                f"{sum(u.voice == 'allison' for u in train_u)} real)", fh)
        model.train()
        t0 = time.time()
        x, y = batch(train_u, batch_size, crop, rng, aug, w)
        x, y = torch.from_numpy(x), torch.from_numpy(y)
        for g in opt.param_groups:
            tf = (wall_s + time.time() - t_start) / (max_minutes * 60) if max_minutes else 0.0
            g["lr"] = lr_at(step, lr, min(300, steps // 10), steps, tf)
        logits = model.phone_head(model(x))
        loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), y.reshape(-1), label_smoothing=0.05)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        step += 1
        seen_s += batch_size * crop_s
        train_s += time.time() - t0
        run_loss += float(loss.detach())
        run_acc += float((logits.argmax(-1) == y).float().mean())
        run_n += 1
        if step % 25 == 0:
            log(f"step {step}/{steps} loss {run_loss / run_n:.3f} acc {run_acc / run_n:.3f} "
                f"lr {opt.param_groups[0]['lr']:.2e} epochs {seen_s / epoch_s:.2f} "
                f"{train_s / max(1, step):.2f} s/step", fh)
            run_loss, run_acc, run_n = 0.0, 0.0, 0
        stop = max_minutes and (wall_s + time.time() - t_start) > max_minutes * 60
        if step % eval_every == 0 or step == steps or stop:
            r = evaluate(model, val_u)
            improved = r["frame_acc"] > best
            if improved:
                best = r["frame_acc"]
            log(f"eval step {step}: val {json.dumps(r)}{' (best)' if improved else ''}", fh)
            if improved:
                checkpoint(ckpt_dir / "best.pt")
            checkpoint(last)
            t_ck = time.time()
        elif time.time() - t_ck > ckpt_minutes * 60:
            checkpoint(last)
            t_ck = time.time()
            log(f"checkpoint {last} at step {step}", fh)
        if stop:
            log(f"stopping at step {step}: --max-minutes {max_minutes} reached", fh)
            break
    checkpoint(last)
    if not (ckpt_dir / "best.pt").exists():
        checkpoint(ckpt_dir / "best.pt")
    log(f"done: step {step}, {seen_s / epoch_s:.2f} epochs, {train_s / 60:.1f} min of training compute, "
        f"best val frame acc {best:.4f}", fh)
    return ckpt_dir / "best.pt"


def load_checkpoint(path: Path) -> tuple[StreamingHubert, dict]:
    st = torch.load(path, map_location="cpu", weights_only=False)
    cfg = EncoderConfig.from_json(st["cfg"])
    model = StreamingHubert(cfg)
    model.load_state_dict(st["model"])
    return model.eval(), st
