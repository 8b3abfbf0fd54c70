"""Training: frame-level phone classification (50 Hz labels from the exact phone timings) of the streaming HuBERT,
on augmented random crops, optionally plus HuBERT's masked prediction of MFCC k-means units (`mask_weight` > 0:
span masks on the projected conv features, cosine-similarity unit head, CE on the masked frames); checkpoint-
resumable (data/checkpoints/encoder/last.pt every few minutes, best.pt on the val split)."""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ..common import log, torch_threads
from ..corpus.phones import PHONES
from .data import AugConfig, SIL_ID, batch, load_corpus, span_mask
from .mfcc import IGNORE, Units, encoder_frame_positions
from .model import MASKED_PREDICTION_PARAMS, EncoderConfig, StreamingHubert, n_frames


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


def masked_unit_loss(model: StreamingHubert, hidden: torch.Tensor, z: torch.Tensor, mask: torch.Tensor,
                     unmasked_weight: float = 0.0) -> tuple[torch.Tensor, dict]:
    """HuBERT's loss: CE of the unit logits on the masked frames (+ `unmasked_weight` x CE on the unmasked ones);
    frames without a unit (z == IGNORE) count in neither. Returns (loss, stats)."""
    logits = model.unit_logits(hidden)
    valid = z != IGNORE
    out = hidden.sum() * 0.0
    stats = {}
    for name, sel, w in (("masked", mask & valid, 1.0), ("unmasked", ~mask & valid, unmasked_weight)):
        n = int(sel.sum())
        if n == 0:
            stats[name] = (0.0, 0.0, 0)
            continue
        ce = F.cross_entropy(logits[sel], z[sel])
        stats[name] = (float(ce.detach()), float((logits[sel].argmax(-1) == z[sel]).float().mean()), n)
        if w:
            out = out + w * ce
    return out, stats


@torch.no_grad()
def evaluate_units(model: StreamingHubert, utts, units: Units, prob: float = 0.08, span: int = 10,
                   seed: int = 0, max_utts: int = 0) -> dict:
    """Masked unit prediction on whole utterances with fixed (seeded) span masks: CE and accuracy on the masked
    frames, accuracy on the unmasked ones, and the unit-prior baselines on the masked frames (always the most
    frequent unit; NLL of the units' own frequencies, i.e. their entropy)."""
    model.eval()
    rng = np.random.default_rng(seed)
    nll = correct = total = correct_u = total_u = 0.0
    counts = np.zeros(units.k, np.int64)
    for u in utts[: max_utts or None]:
        t = n_frames(len(u.audio))
        if t == 0:
            continue
        if u.units is None:
            u.units = units.assign(u.audio)
        z = torch.from_numpy(u.units_at(encoder_frame_positions(t)))
        m = torch.from_numpy(span_mask(rng, 1, t, prob, span))[0]
        logits = model.unit_logits(model(torch.from_numpy(u.audio)[None], m[None]))[0]
        v = z != IGNORE
        sel, uns = m & v, ~m & v
        counts += np.bincount(z[sel].numpy(), minlength=units.k)
        if sel.any():
            nll += float(F.cross_entropy(logits[sel], z[sel], reduction="sum"))
            correct += int((logits[sel].argmax(-1) == z[sel]).sum())
            total += int(sel.sum())
        correct_u += int((logits[uns].argmax(-1) == z[uns]).sum())
        total_u += int(uns.sum())
    p = counts[counts > 0] / max(1, counts.sum())
    return {"unit_acc_masked": correct / max(1, total), "unit_nll_masked": nll / max(1, total),
            "unit_acc_unmasked": correct_u / max(1, total_u), "masked_frames": int(total),
            "unit_prior_acc": float(p.max()) if len(p) else 0.0, "unit_prior_nll": float(-(p * np.log(p)).sum())}


def make_optimizer(model: StreamingHubert, lr: float, core_only: bool = False) -> torch.optim.AdamW:
    """AdamW with two parameter groups: 0 = everything that existed before the masked prediction objective (in
    the old order, so an old optimizer state loads into it), 1 = the masked prediction parameters."""
    core = [p for n, p in model.named_parameters() if n not in MASKED_PREDICTION_PARAMS]
    opt = torch.optim.AdamW(core, lr=lr, weight_decay=0.01, betas=(0.9, 0.98))
    if not core_only:
        add_masked_group(model, opt)
    return opt


def add_masked_group(model: StreamingHubert, opt: torch.optim.AdamW) -> None:
    opt.add_param_group({"params": [p for n, p in model.named_parameters() if n in MASKED_PREDICTION_PARAMS]})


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
          reload_minutes: float = 0.0, mask_weight: float = 0.0, units_path: Path | None = None,
          mask_prob: float = 0.08, mask_span: int = 10, unmasked_weight: float = 0.0,
          phone_input: str = "masked", clean_phone_from: int | None = None) -> Path:
    """`mask_weight` > 0 adds mask_weight x HuBERT's masked prediction loss of the MFCC k-means units in
    `units_path` (mfcc.py) to the phone CE; 0 (default) trains exactly as before (no masking, no unit targets).
    `phone_input`: the phone CE is computed on the masked forward ("masked": one forward, the mask acting like
    SpecAugment time masking) or on a second, unmasked forward of the same batch ("clean": about twice the
    compute, the phone objective sees what run time sees)."""
    # `clean_phone_from`: phone CE on the masked forward before this step, on the unmasked one from it on (the
    # schedule 2.0.0 was trained with); recorded in the checkpoint's objective_history like a manual switch.
    if phone_input not in ("masked", "clean"):
        raise ValueError(f"phone_input must be masked or clean, not {phone_input!r}")
    torch_threads(threads)
    ckpt_dir = Path(ckpt_dir)
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    fh = open(ckpt_dir / "train_log.txt", "a")
    aug = aug or AugConfig()
    units = None
    if mask_weight > 0:
        if units_path is None:
            raise SystemExit("--mask-weight > 0 needs --mfcc-kmeans PATH (python -m adamesh_train.encoder mfcc-kmeans)")
        units = Units.load(Path(units_path))
        if units.k != cfg.n_units:
            cfg = replace(cfg, n_units=units.k)
        log(f"masked prediction: weight {mask_weight}, units {units_path} (K={units.k}, fitted on {units.frames} "
            f"frames), mask prob {mask_prob}, span {mask_span}, unmasked weight {unmasked_weight}, phone CE on the "
            f"{phone_input} input", fh)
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
    opt = make_optimizer(model, lr)
    step, best, seen_s, train_s, wall_s = 0, -1.0, 0.0, 0.0, 0.0
    rng = np.random.default_rng(seed)
    objective = {"weight": mask_weight, "units": str(units_path) if mask_weight > 0 else None, "prob": mask_prob,
                 "span": mask_span, "unmasked_weight": unmasked_weight, "phone_input": phone_input}
    if clean_phone_from is not None and phone_input != "clean":
        objective["clean_phone_from"] = clean_phone_from
    history = []  # [(first step, objective)]: a resumed run may change the objective (recorded for the card)
    if last.exists():
        st = torch.load(last, map_location="cpu", weights_only=False)
        history = list(st.get("objective_history") or [[0, st.get("masked_prediction") or {"weight": 0.0}]])
        if EncoderConfig.from_json(st["cfg"]) != cfg:
            log(f"note: resuming with the checkpoint's config {st['cfg']} (command-line sizes ignored)", fh)
            cfg = EncoderConfig.from_json(st["cfg"])
            model = StreamingHubert(cfg)
            opt = make_optimizer(model, lr)
        if units is not None and units.k != cfg.n_units:
            raise SystemExit(f"{units_path} has K={units.k} units, the checkpoint's unit head {cfg.n_units}")
        missing = model.load_state_dict_compat(st["model"])
        if len(st["opt"]["param_groups"]) == 1:  # a checkpoint from before the masked prediction objective
            opt = make_optimizer(model, lr, core_only=True)
            opt.load_state_dict(st["opt"])
            add_masked_group(model, opt)
        else:
            opt.load_state_dict(st["opt"])
        if missing:
            log(f"note: {last} has no masked prediction parameters ({', '.join(missing)}): initialised", fh)
        step, best, seen_s, train_s = st["step"], st["best"], st["seen_s"], st.get("train_s", 0.0)
        wall_s = st.get("wall_s", 0.0)
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        log(f"resumed from {last} at step {step} (best val {best:.4f}, {seen_s / 3600:.2f} h of audio seen)", fh)
    if not history or history[-1][1] != objective:
        history.append([step, objective])
    crop = int(crop_s * 16000)
    t_ck = time.time()
    t_start = time.time()
    epoch_s = hours * 3600
    run_loss, run_acc, run_n = 0.0, 0.0, 0
    run_m = np.zeros(4)  # masked CE, masked acc, unmasked acc, masked fraction
    step0, run_t = step, 0.0

    def checkpoint(path):
        save(path, model=model.state_dict(), opt=opt.state_dict(), step=step, best=best, seen_s=seen_s,
             train_s=train_s, wall_s=wall_s + time.time() - t_start, rng=rng.bit_generator.state, torch_rng=torch.get_rng_state(), cfg=cfg.to_json(),
             phones=list(PHONES), corpus=str(corpus), seed=seed,
             masked_prediction=objective, objective_history=history)

    while step < steps:
        if reload_minutes and time.time() - t_reload > reload_minutes * 60:
            n_new, w, hours = load_more()
            epoch_s = hours * 3600
            t_reload = time.time()
            log(f"data: +{n_new} utterances, now {len(train_u)} ({hours:.3f} h, "
                f"{sum(u.voice == 'allison' for u in train_u)} real)", fh)
        model.train()
        t0 = time.time()
        if units is None:
            x, y = batch(train_u, batch_size, crop, rng, aug, w)
            x, y, z, mask = torch.from_numpy(x), torch.from_numpy(y), None, None
        else:
            x, y, z = batch(train_u, batch_size, crop, rng, aug, w, units=units)
            mask = torch.from_numpy(span_mask(rng, batch_size, y.shape[1], mask_prob, mask_span))
            x, y, z = torch.from_numpy(x), torch.from_numpy(y), torch.from_numpy(z)
        for g in opt.param_groups:
            tf = (wall_s + time.time() - t_start) / (max_minutes * 60) if max_minutes else 0.0
            g["lr"] = lr_at(step, lr, min(300, steps // 10), steps, tf)
        hidden = model(x, mask)
        clean = phone_input == "clean" or (clean_phone_from is not None and step >= clean_phone_from)
        logits = model.phone_head(model(x) if units is not None and clean else hidden)
        loss = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), y.reshape(-1), label_smoothing=0.05)
        if units is not None:
            mloss, ms = masked_unit_loss(model, hidden, z, mask, unmasked_weight)
            loss = loss + mask_weight * mloss
            run_m += (ms["masked"][0], ms["masked"][1], ms["unmasked"][1], float(mask.float().mean()))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        step += 1
        seen_s += batch_size * crop_s
        train_s += time.time() - t0
        run_t += time.time() - t0
        run_loss += float(loss.detach())
        run_acc += float((logits.argmax(-1) == y).float().mean())
        run_n += 1
        if step % 25 == 0 or (units is not None and step - step0 <= 5):
            mp = ""
            if units is not None:
                a = run_m / run_n
                mp = (f" | masked unit CE {a[0]:.3f} acc {a[1]:.3f} (unmasked acc {a[2]:.3f}, "
                      f"{a[3] * 100:.0f} % masked)")
            log(f"step {step}/{steps} loss {run_loss / run_n:.3f} acc {run_acc / run_n:.3f} "
                f"lr {opt.param_groups[0]['lr']:.2e} epochs {seen_s / epoch_s:.2f} "
                f"{train_s / max(1, step):.2f} s/step (last {run_n}: {run_t / run_n:.2f}){mp}", fh)
            run_loss, run_acc, run_n, run_t = 0.0, 0.0, 0, 0.0
            run_m[:] = 0
        stop = max_minutes and (wall_s + time.time() - t_start) > max_minutes * 60
        if step % eval_every == 0 or step == steps or stop:
            r = evaluate(model, val_u)
            if units is not None:
                r.update(evaluate_units(model, val_u, units, mask_prob, mask_span))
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
    model.load_state_dict_compat(st["model"])
    return model.eval(), st
