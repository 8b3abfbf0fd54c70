"""k-means of the encoder's units: the MFCC targets of masked prediction (mfcc.py) and the 512 speech clusters
shipped with the encoder (release.py, speech_encoder.kmeans512.npy)."""
from __future__ import annotations

import numpy as np
import torch


def kmeans(x: np.ndarray, k: int, iters: int = 30, seed: int = 0) -> tuple[np.ndarray, float]:
    """Lloyd's k-means (k-means++ seeding) on rows of x, squared L2. Returns (centroids [k, D] f32, inertia/N)."""
    g = torch.Generator().manual_seed(seed)
    X = torch.from_numpy(np.ascontiguousarray(x, np.float32))
    n = len(X)
    c = [X[int(torch.randint(n, (1,), generator=g))]]
    d2 = ((X - c[0]) ** 2).sum(1)
    for _ in range(1, k):
        i = int(torch.multinomial(d2 / d2.sum(), 1, generator=g))
        c.append(X[i])
        d2 = torch.minimum(d2, ((X - X[i]) ** 2).sum(1))
    C = torch.stack(c)
    x2 = (X ** 2).sum(1, keepdim=True)
    for _ in range(iters):
        d = x2 - 2 * X @ C.T + (C ** 2).sum(1)[None]
        a = d.argmin(1)
        sums = torch.zeros_like(C).index_add_(0, a, X)
        cnt = torch.bincount(a, minlength=k).float()
        empty = cnt == 0
        C = torch.where(empty[:, None], C, sums / cnt.clamp(min=1)[:, None])
        if empty.any():  # re-seed empty clusters on the worst-fit points
            worst = d.min(1).values.argsort(descending=True)[: int(empty.sum())]
            C[empty] = X[worst]
    d = x2 - 2 * X @ C.T + (C ** 2).sum(1)[None]
    return C.numpy().astype(np.float32), float(d.min(1).values.clamp(min=0).mean())
