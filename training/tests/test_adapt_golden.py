"""The golden fixture of the Rust adapter (tests/fixtures/adapt_golden, expression.golden): the toolkit's replay
options reproduce it, and they change nothing when left at their defaults."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import torch

from adamesh_train.expression import golden, molora
from adamesh_train.expression.profile import read_profile
from adamesh_train.expression.train import adapt

FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "adapt_golden" / "golden.amdb"


def test_fixture_is_reproduced(tmp_path):
    got = golden.make(tmp_path)
    t, meta = read_profile(FIXTURE)
    assert meta["role"] == "adapt_golden" and meta["steps"] == len(got["losses"])
    np.testing.assert_allclose(got["losses"], t["loss"], rtol=1e-4)
    new, _ = read_profile(tmp_path / "golden.amdb")
    # The Rust replay's bound (tests/adapt_golden.rs: 1e-4 absolute, which any real mismatch exceeds). A tighter
    # 1e-5 failed on another CPU (session 9: 1.03e-5 on one weight of 1664 after the 12 Adam steps, torch's float
    # arithmetic differing between CPUs), so it tested the machine, not the code.
    for k in t:
        if k.startswith("merged.") or k.startswith("init."):
            np.testing.assert_allclose(new[k], t[k], rtol=0, atol=1e-4, err_msg=k)


def test_replay_options_apply_and_defaults_are_unchanged():
    base = golden.fixture_model(0)
    feats, track = golden.fixture_reference(0)
    skip = molora.frozen_prefixes("molora")
    # Defaults: two runs of the same seed agree, and equal a run with the options at their default values.
    kw = dict(steps=3, batch=2, crop=16, skip=skip, log=lambda *_: None, time_limit_s=1e9)
    m1, _, r1 = adapt(copy.deepcopy(base), [(feats, track)], **kw)
    m2, _, r2 = adapt(copy.deepcopy(base), [(feats, track)], init_a=None, crop_starts=None, dropout=True,
                      step_log=None, **kw)
    assert r1["final_l1"] == r2["final_l1"]
    # init_a sets A; crop_starts and dropout=False make the run independent of the seed.
    a = {n: [np.full(tuple(x.shape), 0.01, np.float32) for x in m.lora_A] for n, m in molora.adaptable_layers(m1)
         if m.has_lora()}
    logs = []
    for seed in (0, 1):
        log = []
        m, _, _ = adapt(copy.deepcopy(base), [(feats, track)], seed=seed, init_a=a, crop_starts=[[0, 5]] * 3,
                        dropout=False, step_log=log, **kw)
        logs.append([p["loss"] for p in log])
    assert logs[0] == logs[1] and len(logs[0]) == 3
    first = dict(molora.adaptable_layers(m))["head"]
    # A moved from 0.01 by at most 3 Adam steps of lr 2e-3.
    assert torch.allclose(first.lora_A[0], torch.full_like(first.lora_A[0], 0.01), atol=3 * 2e-3 + 1e-6)
