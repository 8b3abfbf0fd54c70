"""Pose-motion descriptor of a person (rule `pose_descriptor`, database 3.0.0) and its normalisation.

The 8 style families are defined by how the head moves per axis, so the descriptor is built from the reference's
raw pose track alone (no encoder features, no VQ latents). Exact definition (src/pose/style.rs follows it):

For the clips of one person (pitch, yaw, roll degrees, 25 fps), in float64:
0. Each clip is cut where the pose jumps: before frame t when |P[t, j] - P[t - 1, j]| > 3 degrees for some axis j
   (JUMP; a reference made of concatenated recordings jumps where they meet, natural motion rarely does: 99 % of
   the training clips stay under 4.3 deg/frame). The parts P_c [T_c, 3] are the clips below.
1. X_c = P_c - mean_t P_c (each part centred on its own mean).
2. std_j   = population std of the pooled X_c[:, j] (all frames of all clips; its mean is 0, so the RMS).
3. vel_j   = population std of the pooled first differences X_c[t, j] - X_c[t - 1, j] (clips with T_c >= 2).
4. low_j   = population std of the pooled 25-frame (1 s) moving averages of X_c: A_c[t] = mean X_c[t .. t + 25)
             for t = 0 .. T_c - 25 (clips with T_c >= 25; 0 if none).
5. range_j = mean over the clips of (q95 - q5) of X_c[:, j], quantiles with numpy's default linear
             interpolation (position q (T_c - 1) in the sorted values).
6. share_j = std_j / (sum_k std_k) (0 if the sum is 0).
7. descriptor = ln(x + 1e-3) of [std, vel, low, range, share] (15 values) and, apart, the mean pose
   m = the mean of all pooled frames of P (3 values, degrees; not logged).

Normalisation (stored in the database): centre = median over the database entries per value, scale =
1.4826 x the median absolute deviation (floored at 1e-9). The scores of rule `pose_descriptor` are in style.py.
"""
from __future__ import annotations

import numpy as np

WINDOW = 25
EPS = 1e-3
JUMP = 3.0
PARTS = ("std", "vel", "low", "range", "share")
DIM = 3 * len(PARTS)


def split_at_jumps(pose: np.ndarray) -> list[np.ndarray]:
    """Step 0: the parts of a [T, 3] track between frame-to-frame jumps of more than JUMP degrees on some axis."""
    p = np.asarray(pose, np.float64).reshape(-1, 3)
    if len(p) < 2:
        return [p] if len(p) else []
    cut = np.flatnonzero((np.abs(np.diff(p, axis=0)) > JUMP).any(1)) + 1
    return np.split(p, cut)


def pose_descriptor(clips) -> tuple[np.ndarray, np.ndarray]:
    """clips: list of pose arrays [T, 3] -> (descriptor [15] float64, mean pose [3] float64)."""
    ps = [part for p in clips for part in split_at_jumps(p) if len(part) > 0]
    if not ps:
        raise ValueError("pose_descriptor needs at least one non-empty clip")
    xs = [p - p.mean(0) for p in ps]
    x = np.concatenate(xs)
    std = x.std(0)
    dv = [np.diff(c, axis=0) for c in xs if len(c) >= 2]
    vel = np.concatenate(dv).std(0) if dv else np.zeros(3)
    lows = []
    for c in xs:
        if len(c) >= WINDOW:
            cs = np.concatenate([np.zeros((1, 3)), np.cumsum(c, 0)])
            lows.append((cs[WINDOW:] - cs[:-WINDOW]) / WINDOW)
    low = np.concatenate(lows).std(0) if lows else np.zeros(3)
    rng = np.mean([np.percentile(c, 95, axis=0) - np.percentile(c, 5, axis=0) for c in xs], axis=0)
    tot = std.sum()
    share = std / tot if tot > 0 else np.zeros(3)
    d = np.log(np.concatenate([std, vel, low, rng, share]) + EPS)
    return d, np.concatenate(ps).mean(0)


def robust_scale(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """rows [N, D] -> (centre = median, scale = 1.4826 MAD floored at 1e-9), float64 [D] each."""
    r = np.asarray(rows, np.float64)
    c = np.median(r, 0)
    s = np.maximum(np.median(np.abs(r - c), 0) * 1.4826, 1e-9)
    return c, s
