"""Expression adapter: MoLoRA, streaming equivalence, ONNX export, profiles, track readers, tiny training.
Random init / synthetic data; fast (< 1 min)."""
from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch

from adamesh_train.arkit import ARKIT_NAMES
from adamesh_train.common import ort_session, sha256_file
from adamesh_train.expression import data as D
from adamesh_train.expression import molora
from adamesh_train.expression.export import check_onnx, export_onnx, streaming_windows
from adamesh_train.expression.model import ExpressionAdapter, ExpressionConfig, StreamingExport
from adamesh_train.expression.personalize import apply_profile, make_profile, weights_sha256
from adamesh_train.expression.profile import ProfileError, read_profile, write_profile
from adamesh_train.expression.train import adapt, load_checkpoint, pretrain

torch.set_num_threads(1)
TINY = dict(feature_dim=16, width=32, heads=2, audio_layers=1, decoder_layers=1, style_layers=1, band=3,
            identity_dim=8, style_dim=8, dropout=0.0)


def tiny(seed=0, **kw):
    torch.manual_seed(seed)
    return ExpressionAdapter(ExpressionConfig(**{**TINY, **kw})).eval()


def synthetic_items(n=6, frames=60, dim=16, seed=0):
    rng = np.random.default_rng(seed)
    items = []
    for k in range(n):
        f = rng.standard_normal((2 * frames, dim)).astype(np.float32)
        e = (1 / (1 + np.exp(-f[::2, :1] @ rng.standard_normal((1, 52))))).astype(np.float32)
        items.append({"id": f"u{k}", "persona": f"p{k % 2}", "split": "train", "features": f, "expression": e,
                      "frame_phone": rng.integers(0, 40, frames)})
    return items


def test_receptive_field_window_equals_full_sequence():
    m = tiny()
    cfg = m.cfg
    R = cfg.receptive_field()
    f = torch.randn(1, 2 * 50, cfg.feature_dim)
    i, s = torch.randn(1, 8), torch.randn(1, 8)
    with torch.no_grad():
        full = m.decode(f, i, s)
        for t in (R, R + 3, 49):
            w = m.decode(f[:, 2 * (t - R): 2 * (t + 1)], i, s)
            assert torch.allclose(w[0, -1], full[0, t], atol=1e-6)
        # causality: changing the future does not change the past
        g = f.clone(); g[:, 60:] += 1.0
        assert torch.allclose(m.decode(g, i, s)[0, :30], full[0, :30], atol=1e-6)
        # and the receptive field is not larger than claimed: one frame too little context differs
        w = m.decode(f[:, 2 * (40 - R + 1): 2 * 41], i, s)
        assert not torch.allclose(w[0, -1], full[0, 40], atol=1e-6)


@pytest.mark.parametrize("mode", ["molora", "lora"])
def test_lora_starts_at_identity_and_merges_exactly(mode):
    m = tiny()
    f, r = torch.randn(2, 40, 16), torch.rand(2, 30, 52)
    with torch.no_grad():
        y0 = m(f, r, r)
    params = molora.setup_adaptation(m, mode, rank=4)
    with torch.no_grad():
        assert torch.allclose(m(f, r, r), y0, atol=1e-6)  # B = 0
        for p in params:
            if p.dim() == 2 and p.shape[1] <= 32 and p.abs().sum() == 0:
                p.normal_(0, 0.05)  # non-zero B
        y1 = m(f, r, r)
        assert (y1 - y0).abs().max() > 1e-4
        molora.merge_all(m)
        assert not any(l.has_lora() for _, l in molora.adaptable_layers(m))
        assert torch.allclose(m(f, r, r), y1, atol=1e-5)
    n_lin = sum(1 for _, l in molora.adaptable_layers(m) if isinstance(l, torch.nn.Linear))
    n_conv = sum(1 for _, l in molora.adaptable_layers(m) if isinstance(l, torch.nn.Conv1d))
    assert n_lin > 10 and n_conv >= 4  # every linear and conv1d layer of all four modules


def test_molora_ranks_and_trainable_sets():
    m = tiny()
    params = molora.setup_adaptation(m, "molora")
    layer = m.decoder[0].ff1.l1
    assert layer.lora_ranks == [4, 8, 16, 32]
    assert [a.shape[0] for a in layer.lora_A] == [4, 8, 16, 32]
    assert m.decoder[0].conv.dw.lora_ranks == [4, 5, 5, 5]  # depthwise conv: rank <= k = 5
    ids = {id(p) for p in params}
    assert all(p.requires_grad == (id(p) in ids) for p in m.parameters())
    assert all(".lora_" in n for n, p in m.named_parameters() if p.requires_grad)
    m2 = tiny()
    full = molora.setup_adaptation(m2, "full")
    assert len(full) == len(list(m2.parameters()))


def test_onnx_export_contract_and_agreement(tmp_path):
    m = tiny()
    p = tmp_path / "e.onnx"
    meta = export_onnx(m, p, "test-0")
    sess = ort_session(p)
    md = sess.get_modelmeta().custom_metadata_map
    assert md["role"] == "expression" and md["frame_rate"] == "25" and md["input_rate"] == "50"
    assert md["lookahead"] == "0" and int(md["context"]) == m.cfg.receptive_field()
    assert md["output_names"].split(",") == list(ARKIT_NAMES) and md["feature_dim"] == "16"
    ins = {i.name: i.shape for i in sess.get_inputs()}
    assert ins["identity"] == [1, 8] and ins["style"] == [1, 8] and ins["features"][2] == 16
    chk = check_onnx(m, p, frames=60)
    assert chk["ort_vs_torch"] < 1e-4 and chk["window_vs_full"] < 1e-4
    for t in (2, 18, 64):  # odd/short windows: [1, T/2, 52]
        y = sess.run(None, {"features": np.zeros((1, t, 16), np.float32), "identity": np.zeros((1, 8), np.float32),
                            "style": np.zeros((1, 8), np.float32)})[0]
        assert y.shape == (1, t // 2, 52) and (y >= 0).all() and (y <= 1).all()
    rng = np.random.default_rng(1)
    f = rng.standard_normal((1, 80, 16)).astype(np.float32)
    z = np.zeros((1, 8), np.float32)
    full = sess.run(None, {"features": f, "identity": z, "style": z})[0][0]
    win = streaming_windows(sess, f, z, z, int(md["context"]), step=1)
    assert np.abs(win - full).max() < 1e-5


def test_profile_roundtrip_and_corruption(tmp_path):
    t = {"identity": np.arange(4, dtype=np.float32), "x.lora.A0": np.ones((2, 3), np.float32),
         "n": np.array([1, 2], np.int64)}
    p = tmp_path / "a.profile"
    write_profile(p, t, {"name": "me"})
    back, meta = read_profile(p)
    assert meta["name"] == "me" and set(back) == set(t)
    for k in t:
        assert np.array_equal(back[k], t[k]) and back[k].dtype == t[k].dtype
    raw = bytearray(p.read_bytes())
    raw[-3] ^= 0xFF
    (tmp_path / "b.profile").write_bytes(bytes(raw))
    with pytest.raises(ProfileError, match="checksum"):
        read_profile(tmp_path / "b.profile")
    (tmp_path / "c.profile").write_bytes(b"PK\x03\x04" + bytes(raw[4:]))
    with pytest.raises(ProfileError, match="not an AdaMesh container"):
        read_profile(tmp_path / "c.profile")


def test_track_readers_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    tr = rng.random((40, 52)).astype(np.float32)
    D.write_jsonl_track(tmp_path / "t.jsonl", tr)
    assert np.allclose(D.read_track(tmp_path / "t.jsonl"), tr, atol=1e-6)
    D.write_livelink_csv(tmp_path / "t.csv", tr)
    assert np.allclose(D.read_track(tmp_path / "t.csv", csv_fps=25), tr, atol=1e-5)
    # 60 fps LiveLink recording resampled to 25 fps
    t60 = np.arange(120) / 60.0
    ramp = np.repeat(t60[:, None], 52, 1).astype(np.float32) / 2
    D.write_livelink_csv(tmp_path / "r.csv", ramp, fps=60)
    got = D.read_track(tmp_path / "r.csv")
    assert got.shape[0] == 50 and np.allclose(got[:, 0], np.arange(50) / 25 / 2, atol=2e-3)


def test_tiny_pretrain_resume_adapt_profile(tmp_path):
    items = synthetic_items()
    cfg = ExpressionConfig(**TINY)
    pretrain(items, items[:2], tmp_path / "ck", cfg, steps=4, batch=2, crop=20, seed=0, log=lambda *_: None)
    m, obj = load_checkpoint(tmp_path / "ck" / "last.pt")
    assert obj["step"] == 4
    pretrain(items, items[:2], tmp_path / "ck", cfg, steps=6, batch=2, crop=20, seed=0, log=lambda *_: None)
    m, obj = load_checkpoint(tmp_path / "ck" / "last.pt")
    assert obj["step"] == 6 and abs(m.identity_ref).sum() > 0
    base_sha = weights_sha256(m)
    before = {k: v.clone() for k, v in m.state_dict().items()}
    clips = [(it["features"], it["expression"]) for it in items[:2]]
    ad, ref, rep = adapt(m, clips, mode="molora", steps=3, batch=2, crop=20, log=lambda *_: None)
    for k, v in ad.state_dict().items():
        if ".lora_" not in k:
            assert torch.equal(v, before[k]), k  # only the MoLoRA parameters are trained
    prof = tmp_path / "me.profile"
    make_profile(prof, ad, ref, base_sha, rep)
    with torch.no_grad():
        i = ad.encode_reference(torch.from_numpy(ref)[None], torch.from_numpy(ref)[None])
        f = torch.from_numpy(items[3]["features"])[None]
        y_adapted = ad.decode(f, *i)
    base, _ = load_checkpoint(tmp_path / "ck" / "last.pt")
    ii, ss, meta, _ = apply_profile(base, prof)
    with torch.no_grad():
        assert torch.allclose(base.decode(f, ii, ss), y_adapted, atol=1e-5)  # merged == unmerged
    # exported with the profile's vectors as inputs (offsets from the zero points)
    with torch.no_grad():
        y = StreamingExport(base)(f, ii - base.identity_ref, ss - base.style_ref)
    assert torch.allclose(y, y_adapted, atol=1e-5)
    other = tiny(seed=5)
    with pytest.raises(ValueError, match="base weights"):
        apply_profile(other, prof)


def test_pretrain_init_starts_a_new_run_from_given_weights(tmp_path):
    """--init: weights from another run (e.g. before a speech encoder change), step 0, fresh optimizer; with lr 0
    the new run's weights are the source's; a different architecture is refused."""
    items = synthetic_items()
    cfg = ExpressionConfig(**TINY)
    pretrain(items, items[:2], tmp_path / "a", cfg, steps=3, batch=2, crop=20, seed=0, log=lambda *_: None)
    src, _ = load_checkpoint(tmp_path / "a" / "last.pt")
    pretrain(items, items[:2], tmp_path / "b", cfg, steps=1, batch=2, crop=20, lr=0.0, seed=1,
             init=tmp_path / "a" / "last.pt", log=lambda *_: None)
    m, obj = load_checkpoint(tmp_path / "b" / "last.pt")
    assert obj["step"] == 1  # a new run, not a resume of a's 3 steps
    for k, v in src.state_dict().items():
        assert torch.allclose(m.state_dict()[k], v), k
    with pytest.raises(ValueError, match="differs"):
        pretrain(items, items[:2], tmp_path / "c", ExpressionConfig(**{**TINY, "width": 16}), steps=1, batch=2,
                 crop=20, init=tmp_path / "a" / "last.pt", log=lambda *_: None)


def test_cli_adapt_from_wav_and_csv_then_export(tmp_path):
    from pathlib import Path

    from adamesh_train.corpus.audio import wav_bytes
    from adamesh_train.expression.__main__ import main

    enc = Path(__file__).resolve().parents[2] / "tests/fixtures/models/fixture_speech_encoder.onnx"
    cfg = ExpressionConfig(**{**TINY, "feature_dim": 64})
    items = synthetic_items(dim=64)
    pretrain(items, [], tmp_path / "ck", cfg, steps=2, batch=2, crop=20, log=lambda *_: None)
    rng = np.random.default_rng(0)
    (tmp_path / "ref.wav").write_bytes(wav_bytes(0.1 * rng.standard_normal(32000).astype(np.float32)))
    D.write_livelink_csv(tmp_path / "ref.csv", rng.random((50, 52)).astype(np.float32), fps=25)
    main(["adapt", "--model", str(tmp_path / "ck/last.pt"), "--encoder", str(enc), "--audio",
          str(tmp_path / "ref.wav"), "--track", str(tmp_path / "ref.csv"), "--csv-fps", "25", "--steps", "2",
          "--out", str(tmp_path / "me.profile")])
    tensors, meta = read_profile(tmp_path / "me.profile")
    assert meta["adaptation"]["mode"] == "molora" and tensors["style_sequence"].shape[1] == 52 and 45 <= tensors["style_sequence"].shape[0] <= 50
    assert tensors["identity"].shape == (8,) and any(".lora.A3" in k for k in tensors)
    main(["export", "--model", str(tmp_path / "ck/last.pt"), "--profile", str(tmp_path / "me.profile"),
          "--out", str(tmp_path / "me.onnx")])
    md = ort_session(tmp_path / "me.onnx").get_modelmeta().custom_metadata_map
    assert md["role"] == "expression" and md["profile"] == "me"


def test_profile_embeds_merged_model_equal_to_export_profile(tmp_path):
    """adapt --base-onnx embeds `expression_model` (u8) = the bytes of `export --profile` with the same version and
    description; it has the base model's I/O and zero points: fed the profile's identity/style it gives the adapted
    model's output, and zeros give the same face as the base model's zero inputs would after merging."""
    from pathlib import Path

    from adamesh_train.corpus.audio import wav_bytes
    from adamesh_train.expression.__main__ import main

    enc = Path(__file__).resolve().parents[2] / "tests/fixtures/models/fixture_speech_encoder.onnx"
    cfg = ExpressionConfig(**{**TINY, "feature_dim": 64})
    items = synthetic_items(dim=64)
    pretrain(items, [], tmp_path / "ck", cfg, steps=2, batch=2, crop=20, log=lambda *_: None)
    ck = str(tmp_path / "ck/last.pt")
    main(["export", "--model", ck, "--out", str(tmp_path / "base.onnx"), "--version", "9.9.9", "--description", "d"])
    rng = np.random.default_rng(1)
    (tmp_path / "ref.wav").write_bytes(wav_bytes(0.1 * rng.standard_normal(32000).astype(np.float32)))
    D.write_jsonl_track(tmp_path / "ref.jsonl", rng.random((50, 52)).astype(np.float32))
    main(["adapt", "--model", ck, "--encoder", str(enc), "--audio", str(tmp_path / "ref.wav"), "--track",
          str(tmp_path / "ref.jsonl"), "--steps", "3", "--base-onnx", str(tmp_path / "base.onnx"),
          "--out", str(tmp_path / "me.profile")])
    tensors, meta = read_profile(tmp_path / "me.profile")
    emb = tensors["expression_model"]
    assert emb.dtype == np.uint8 and emb.ndim == 1
    assert meta["base_model_sha256"] == sha256_file(tmp_path / "base.onnx")
    assert meta["expression_model_sha256"] == hashlib.sha256(emb.tobytes()).hexdigest()
    main(["export", "--model", ck, "--profile", str(tmp_path / "me.profile"), "--out", str(tmp_path / "me.onnx"),
          "--version", "9.9.9", "--description", "d"])
    assert (tmp_path / "me.onnx").read_bytes() == emb.tobytes()
    (tmp_path / "emb.onnx").write_bytes(emb.tobytes())
    sess, base_sess = ort_session(tmp_path / "emb.onnx"), ort_session(tmp_path / "base.onnx")
    md, bmd = sess.get_modelmeta().custom_metadata_map, base_sess.get_modelmeta().custom_metadata_map
    assert md["profile"] == "me" and md["base_model_sha256"] == meta["base_model_sha256"]
    for k in ("role", "version", "context", "lookahead", "feature_dim", "identity_dim", "style_dim", "output_names"):
        assert md[k] == bmd[k], k
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [(i.name, i.shape) for i in base_sess.get_inputs()]
    assert [o.name for o in sess.get_outputs()] == [o.name for o in base_sess.get_outputs()]
    # same zero points as the base, profile vectors fed as they are == the torch model with the profile applied
    f = rng.standard_normal((1, 60, 64)).astype(np.float32)
    feed = {"features": f, "identity": tensors["identity"][None], "style": tensors["style"][None]}
    y = sess.run(None, feed)[0]
    base, _ = load_checkpoint(ck)
    ii, ss, _, _ = apply_profile(base, tmp_path / "me.profile")
    with torch.no_grad():
        yt = base.decode(torch.from_numpy(f), ii, ss).numpy()
        y0 = base.decode(torch.from_numpy(f), base.identity_ref[None], base.style_ref[None]).numpy()
    assert np.abs(y - yt).max() < 1e-5
    z = {"features": f, "identity": np.zeros((1, 8), np.float32), "style": np.zeros((1, 8), np.float32)}
    assert np.abs(sess.run(None, z)[0] - y0).max() < 1e-5
    # a corrupted embedded model is refused
    raw = bytearray((tmp_path / "me.profile").read_bytes())
    raw[-200] ^= 0x01
    (tmp_path / "bad.profile").write_bytes(bytes(raw))
    with pytest.raises(ProfileError, match="checksum"):
        read_profile(tmp_path / "bad.profile")


def test_lip_loss_and_sealed_mask():
    from adamesh_train.arkit import INDEX
    from adamesh_train.expression.train import expression_loss, sealed_mask

    jaw, close = INDEX["jawOpen"], INDEX["mouthClose"]
    t = torch.full((1, 10, 52), 0.1)
    t[0, 4, close] = 0.1  # sealed on frame 4 (gap 0), open elsewhere
    t[0, :, close] = torch.where(torch.arange(10) == 4, 0.1, 0.0)
    bil = torch.zeros(1, 10, dtype=torch.bool); bil[0, 4] = True
    assert sealed_mask(t)[0].tolist() == bil[0].tolist()
    l0, p0 = expression_loss(t.clone(), t, bilabial=bil, lip_weight=1.0)
    assert p0["lip"] == 0.0 and float(l0) == 0.0
    open_ = t.clone(); open_[0, 4, close] = 0.0          # the prediction misses the closure
    late = t.clone(); late[0, 6, close] = 0.1            # the same error on a non-p/b/m frame
    _, pa = expression_loss(open_, t, bilabial=bil, lip_weight=1.0)
    _, pb = expression_loss(late, t, bilabial=bil, lip_weight=1.0)
    assert pa["lip"] > 5 * pb["lip"] > 0
    _, pc = expression_loss(open_, t)                     # v1.0.0 loss: no lip term
    assert "lip" not in pc


def test_ablation_flags_zero_the_encoders():
    m = tiny(use_style=False)
    a, b = torch.rand(1, 30, 52), torch.rand(1, 30, 52)
    i1, s1 = m.encode_reference(a, a)
    i2, s2 = m.encode_reference(a, b)
    assert torch.equal(s1, torch.zeros_like(s1)) and torch.equal(s1, s2) and torch.equal(i1, i2)
    m = tiny(use_identity=False)
    i1, s1 = m.encode_reference(a, a)
    assert torch.equal(i1, torch.zeros_like(i1)) and s1.abs().sum() > 0
    cfg = ExpressionConfig.from_json({**TINY})  # old checkpoints (no flags) load with both encoders on
    assert cfg.use_style and cfg.use_identity


def test_augmented_features_are_deterministic_and_sampled(tmp_path):
    """v1.2 training data: augmented copies keep the length (the face track's timing), differ from the clean
    audio and between copies, repeat exactly; load_items caches them; the sampler reads every variant."""
    from pathlib import Path

    from adamesh_train.corpus.audio import wav_bytes
    from adamesh_train.expression.train import Sampler

    rng = np.random.default_rng(1)
    x = (0.1 * rng.standard_normal(16000)).astype(np.float32)
    a1, a1b, a2 = D.augmented_audio(x, "u0", 1), D.augmented_audio(x, "u0", 1), D.augmented_audio(x, "u0", 2)
    assert a1.shape == x.shape and np.array_equal(a1, a1b)
    assert not np.allclose(a1, x) and not np.allclose(a1, a2)
    assert np.isfinite(a1).all() and np.abs(a1).max() <= 1.0

    corpus = tmp_path / "corpus"
    (corpus / "wav").mkdir(parents=True)
    (corpus / "wav/u0.wav").write_bytes(wav_bytes(x))
    np.savez(corpus / "u0.npz", expression=rng.random((25, 52)).astype(np.float32),
             frame_phone=rng.integers(0, 40, 25))
    row = {"id": "u0", "persona": "p0", "split": "train", "wav": "wav/u0.wav", "npz": "u0.npz"}
    enc = D.Encoder(Path(__file__).resolve().parents[2] / "tests/fixtures/models/fixture_speech_encoder.onnx")
    items = D.load_items(corpus, [row], enc, tmp_path / "feat", aug_copies=2)
    var = items[0]["feature_variants"]
    assert len(var) == 3 and all(v.shape == items[0]["features"].shape for v in var)
    assert np.array_equal(var[0], items[0]["features"]) and not np.allclose(var[1], var[0])
    assert (D.feature_dir(tmp_path / "feat", enc) / "aug2" / "u0.npy").exists()
    again = D.load_items(corpus, [row], enc, tmp_path / "feat", aug_copies=2)  # from the cache
    assert np.array_equal(again[0]["feature_variants"][2], var[2])

    seen = set()
    s = Sampler(items, 10, np.random.default_rng(0))
    for _ in range(40):
        f, _, _ = s.batch(1)
        seen.add(next(k for k, v in enumerate(var) if any(np.array_equal(f[0].numpy(), v[2 * o: 2 * o + 20])
                                                         for o in range(len(items[0]["expression"]) - 9))))
    assert seen == {0, 1, 2}


def test_weights_container_roundtrip_and_role_check(tmp_path):
    """models/expression.weights.amdb: what `adapt` starts from, without pickle."""
    from adamesh_train.expression.profile import write_profile
    from adamesh_train.expression.train import save_weights

    m = tiny(seed=3)
    save_weights(tmp_path / "w.amdb", m, 42, {"note": "x"})
    m2, obj = load_checkpoint(tmp_path / "w.amdb")
    assert obj["step"] == 42 and json.loads(obj["extra"])["note"] == "x"
    assert m2.cfg == m.cfg
    for (k, a), (_, b) in zip(m.state_dict().items(), m2.state_dict().items()):
        assert torch.equal(a, b), k
    write_profile(tmp_path / "other.amdb", {"x": np.zeros(2, np.float32)}, {"role": "pose_styles"})
    with pytest.raises(ValueError, match="expected expression_weights"):
        load_checkpoint(tmp_path / "other.amdb")


def test_bundled_weights_are_the_shipped_onnx():
    """The bundled weights and models/expression.onnx are one model (adapt checks the same before it writes)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    m, _ = load_checkpoint(root / "models/expression.weights.amdb")
    assert check_onnx(m, root / "models/expression.onnx")["ort_vs_torch"] < 1e-4
