"""Speech encoder (adamesh_train.encoder): export contract, ONNX vs torch, streaming (the runtime's windows) vs
full context, int8 variant, real-HuBERT export path, labels/augmentation, a resumable training run. Random
weights and synthetic data only: fast (< 1 min on 2 cores)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from adamesh_train.corpus.phones import PHONES
from adamesh_train.encoder import data as D
from adamesh_train.encoder.model import EncoderConfig, StreamingHubert, n_frames
from adamesh_train.encoder.onnx_io import export_encoder, full, quantize_int8, read_metadata, run, session, \
    windowed

TINY = EncoderConfig(hidden=32, heads=2, ffn=64, conv_dim=(16,) * 7, pos_kernel=3, pos_groups=4, left=(3, 2),
                     right=(1, 2), dropout=0.0)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.manual_seed(0)
    torch.set_num_threads(1)
    model = StreamingHubert(TINY).eval()
    path = export_encoder(model, tmp_path_factory.mktemp("enc") / "enc.onnx", "test-0")
    return model, path


def _audio(n, seed=0):
    r = np.random.default_rng(seed)
    t = np.arange(n) / 16000
    return (0.1 * np.sin(2 * np.pi * 220 * t) * (1 + np.sin(2 * np.pi * 3 * t)) + 0.02 * r.standard_normal(n)
            ).astype(np.float32)


def test_geometry_of_the_config():
    assert TINY.context == 3 + 2 + 1 and TINY.lookahead == 1 + 2 + 1
    assert EncoderConfig().context == 25 and EncoderConfig().lookahead == 4
    assert EncoderConfig(pos_kernel=2).lookahead == 3  # even kernel: HuBERT's same-pad drops the last output


def test_export_metadata_matches_the_runtime_contract(tiny):
    _, path = tiny
    m = read_metadata(path)
    want = {"role": "speech_encoder", "version": "test-0", "sample_rate": "16000", "frame_rate": "50",
            "feature_dim": "32", "hop": "320", "receptive_field": "400", "context": "6", "lookahead": "4"}
    assert {k: m[k] for k in want} == want
    s = session(path)
    (i,), (o,) = s.get_inputs(), s.get_outputs()
    assert i.name == "input_values" and i.type == "tensor(float)" and len(i.shape) == 2 and i.shape[0] == 1
    assert o.name == "last_hidden_state" and o.type == "tensor(float)" and o.shape[0] == 1 and o.shape[2] == 32


@pytest.mark.parametrize("n", [400, 719, 720, 16000, 23456])
def test_frame_count_and_onnx_matches_torch(tiny, n):
    model, path = tiny
    x = _audio(n, n)
    y = run(session(path), x)
    assert y.shape == (n_frames(n), 32) == ((n - 400) // 320 + 1, 32)
    with torch.no_grad():
        yt = model(torch.from_numpy(x)[None])[0].numpy()
    assert np.abs(y - yt).max() < 1e-4


@pytest.mark.parametrize("step", [1, 2, 3])
def test_windowed_equals_full_context(tiny, step):
    """The runtime's windows (context + step + lookahead) give the full-utterance features exactly."""
    model, path = tiny
    s = session(path)
    f = lambda a: run(s, a)
    x = _audio(16000 * 2 + 123, 7)
    w = windowed(f, x, TINY.context, step, TINY.lookahead)
    ref = full(f, x, TINY.lookahead, step)
    assert w.shape == ref.shape
    assert np.abs(w - ref).max() < 2e-5


def test_windowed_differs_when_the_window_is_too_small(tiny):
    """Sensitivity check of the test above: one frame less of context or lookahead changes the features."""
    model, path = tiny
    s = session(path)
    f = lambda a: run(s, a)
    x = _audio(16000 + 5000, 3)
    ref = full(f, x, TINY.lookahead, 2)
    assert np.abs(windowed(f, x, TINY.context - 1, 2, TINY.lookahead) - ref).max() > 1e-4
    lo = windowed(f, x, TINY.context, 2, TINY.lookahead - 1)
    assert np.abs(lo - full(f, x, TINY.lookahead - 1, 2)).max() > 1e-4


def test_int8_variant_keeps_the_contract_and_stays_close(tiny, tmp_path):
    _, path = tiny
    q = quantize_int8(path, tmp_path / "enc.int8.onnx")
    m = read_metadata(q)
    assert m["role"] == "speech_encoder" and m["context"] == "6" and "int8" in m["quantization"]
    x = _audio(16000, 1)
    a, b = run(session(path), x), run(session(q), x)
    assert a.shape == b.shape
    assert np.linalg.norm(a - b) / np.linalg.norm(a) < 0.1


def test_real_hubert_export_path_on_a_random_config(tmp_path):
    from transformers import HubertConfig

    from adamesh_train.encoder.hubert_export import export_pretrained

    cfg = HubertConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                       conv_dim=(16,) * 7, num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=4,
                       feat_extract_norm="group", do_stable_layer_norm=False)
    cfg.save_pretrained(tmp_path / "hub")
    p = export_pretrained(str(tmp_path / "hub"), tmp_path / "hubert.onnx", context=50, lookahead=4,
                          random_init=True)
    m = read_metadata(p)
    assert m["role"] == "speech_encoder" and m["feature_dim"] == "32" and m["streaming_consistent"] == "false"
    assert m["hop"] == "320" and m["receptive_field"] == "400"
    y = run(session(p), _audio(8000))
    assert y.shape == (n_frames(8000), 32)
    bad = HubertConfig(conv_stride=(5, 2, 2, 2, 2, 2, 1))
    with pytest.raises(ValueError, match="hop"):
        export_pretrained("x", tmp_path / "bad.onnx", random_init=True, config=bad)


def _fake_utt(n=16000 * 3, seed=0):
    ends = np.arange(800, n + 1, 800)
    ends[-1] = n
    ids = np.random.default_rng(seed).integers(0, len(PHONES), len(ends))
    return D.Utt("u", "train", "v", _audio(n, seed), ids, ends)


def test_frame_labels_are_the_phone_at_the_receptive_field_centre():
    u = _fake_utt()
    y = u.frame_labels()
    assert len(y) == n_frames(len(u.audio))
    for i in (0, 1, 2, 3, 10, len(y) - 1):
        c = i * 320 + 200
        assert y[i] == u.phone_id[np.searchsorted(u.phone_end, c, side="right")]


def test_crops_and_augmentation():
    u = _fake_utt()
    rng = np.random.default_rng(0)
    aug = D.AugConfig(p_speed=1, p_reverb=1, p_band=1, p_noise=1)
    for _ in range(5):
        x, y = D.sample_crop(u, 16000, rng, aug)
        assert x.shape == (16000,) and y.shape == (n_frames(16000),) and np.isfinite(x).all()
        assert np.abs(x).max() <= 1.0
    x, y = D.sample_crop(u, 16000 * 5, rng, None)  # longer than the utterance: zero padded, silence labels
    assert y[-1] == D.SIL_ID and np.all(x[len(u.audio):] == 0)
    x, y = D.sample_crop(u, 8000, np.random.default_rng(1), None)
    # no speed change: the crop's labels equal the utterance's labels at the crop offset
    full_y = u.frame_labels()
    start = next(s for s in range(0, len(u.audio) - 8000 + 1) if np.array_equal(u.audio[s:s + 8000], x))
    assert start % 320 != 0 or np.array_equal(y, full_y[start // 320:start // 320 + len(y)])


def _fake_corpus(root, n_utts=6):
    from adamesh_train.corpus.audio import wav_bytes
    from adamesh_train.corpus.writer import npz_bytes

    rows = []
    for i in range(n_utts):
        split = ["train", "train", "train", "val", "test", "real"][i % 6]
        u = _fake_utt(16000 * 2, i)
        uid = f"{split}-{i}"
        (root / "wav" / split).mkdir(parents=True, exist_ok=True)
        (root / "arrays" / split).mkdir(parents=True, exist_ok=True)
        (root / f"wav/{split}/{uid}.wav").write_bytes(wav_bytes(u.audio))
        (root / f"arrays/{split}/{uid}.npz").write_bytes(npz_bytes({
            "phone_id": u.phone_id.astype(np.int16), "phone_start": np.r_[0, u.phone_end[:-1]].astype(np.int32),
            "phone_end": u.phone_end.astype(np.int32)}))
        rows.append({"id": uid, "split": split, "voice": "allison" if split == "real" else "v",
                     "wav": f"wav/{split}/{uid}.wav", "npz": f"arrays/{split}/{uid}.npz"})
    (root / "manifest.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_training_runs_checkpoints_and_resumes(tmp_path):
    from adamesh_train.encoder.train import load_checkpoint, train

    _fake_corpus(tmp_path / "c")
    ck = tmp_path / "ck"
    kw = dict(batch_size=2, crop_s=1.0, lr=1e-3, seed=0, threads=1, cfg=TINY, eval_every=3)
    train([tmp_path / "c"], ck, 3, **kw)
    st = torch.load(ck / "last.pt", weights_only=False)
    assert st["step"] == 3 and (ck / "best.pt").exists()
    train([tmp_path / "c"], ck, 5, **kw)
    assert torch.load(ck / "last.pt", weights_only=False)["step"] == 5
    assert "resumed from" in (ck / "train_log.txt").read_text()
    model, _ = load_checkpoint(ck / "best.pt")
    assert model.cfg == TINY


def test_split_graphs_equal_the_parent(tmp_path):
    """The runtime's incremental encoder graphs (front-end on new samples + context on cached frame features)
    reproduce the parent encoder; the split carries the contract metadata and the parent's sha256."""
    import hashlib
    import shutil

    from adamesh_train.encoder.onnx_io import read_metadata
    from adamesh_train.encoder.split import split

    src = Path(__file__).resolve().parents[2] / "tests/fixtures/models/fixture_speech_encoder.onnx"
    model = tmp_path / "enc.onnx"
    shutil.copy(src, model)
    front, ctx, rep = split(model)
    assert rep["split_vs_parent_max_abs"] < 1e-4 and rep["frontend_chunked_vs_whole_max_abs"] < 1e-5
    sha = hashlib.sha256(model.read_bytes()).hexdigest()
    for p, role in ((front, "speech_encoder_frontend"), (ctx, "speech_encoder_context")):
        m = read_metadata(p)
        assert m["role"] == role and m["parent_sha256"] == sha and m["hop"] == "320"
