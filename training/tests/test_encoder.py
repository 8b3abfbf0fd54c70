"""Speech encoder (adamesh_train.encoder): export contract, ONNX vs torch, streaming (the runtime's windows) vs
full context, int8 variant, real-HuBERT export path, labels/augmentation, a resumable training run. Random
weights and synthetic data only: fast (< 1 min on 2 cores)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from adamesh_train.common import ort_session
from adamesh_train.corpus.phones import PHONES
from adamesh_train.encoder import data as D
from adamesh_train.encoder.model import EncoderConfig, StreamingHubert, n_frames
from adamesh_train.encoder.onnx_io import export_encoder, full, quantize_int8, read_metadata, run, windowed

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
    s = ort_session(path)
    (i,), (o,) = s.get_inputs(), s.get_outputs()
    assert i.name == "input_values" and i.type == "tensor(float)" and len(i.shape) == 2 and i.shape[0] == 1
    assert o.name == "last_hidden_state" and o.type == "tensor(float)" and o.shape[0] == 1 and o.shape[2] == 32


@pytest.mark.parametrize("n", [400, 719, 720, 16000, 23456])
def test_frame_count_and_onnx_matches_torch(tiny, n):
    model, path = tiny
    x = _audio(n, n)
    y = run(ort_session(path), x)
    assert y.shape == (n_frames(n), 32) == ((n - 400) // 320 + 1, 32)
    with torch.no_grad():
        yt = model(torch.from_numpy(x)[None])[0].numpy()
    assert np.abs(y - yt).max() < 1e-4


@pytest.mark.parametrize("step", [1, 2, 3])
def test_windowed_equals_full_context(tiny, step):
    """The runtime's windows (context + step + lookahead) give the full-utterance features exactly."""
    model, path = tiny
    s = ort_session(path)
    f = lambda a: run(s, a)
    x = _audio(16000 * 2 + 123, 7)
    w = windowed(f, x, TINY.context, step, TINY.lookahead)
    ref = full(f, x, TINY.lookahead, step)
    assert w.shape == ref.shape
    assert np.abs(w - ref).max() < 2e-5


def test_windowed_differs_when_the_window_is_too_small(tiny):
    """Sensitivity check of the test above: one frame less of context or lookahead changes the features."""
    model, path = tiny
    s = ort_session(path)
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
    a, b = run(ort_session(path), x), run(ort_session(q), x)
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
    y = run(ort_session(p), _audio(8000))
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


# --- masked prediction of MFCC k-means units (HuBERT's first iteration) ----------------------------------------
from adamesh_train.encoder import mfcc as M  # noqa: E402


def test_mfcc_frames_are_the_encoder_frames_at_twice_the_rate():
    """MFCC frame j covers samples [160 j, 160 j + 400): the count follows the encoder's formula at hop 160, and
    encoder frame t (samples [320 t, 320 t + 400)) is exactly MFCC frame 2 t."""
    for n in (399, 400, 559, 560, 719, 720, 16000, 23456):
        f = M.mfcc(_audio(n, n))
        assert f.shape == (M.n_mfcc_frames(n), 39) == (max(0, (n - 400) // 160 + 1), 39)
        t = n_frames(n)
        j = M.mfcc_frame_of(M.encoder_frame_positions(t))
        assert np.array_equal(j, 2 * np.arange(t)) and (t == 0 or j[-1] < len(f))
    # timing: a click at sample s lifts c0 of exactly the frames whose window holds it (or its pre-emphasis echo)
    s = 5000
    x = np.zeros(16000, np.float32)
    x[s] = 0.5
    c0 = M.mfcc(x)[:, 0]
    j = np.arange(len(c0))
    holds = ((160 * j <= s) & (s < 160 * j + 400)) | ((160 * j <= s + 1) & (s + 1 < 160 * j + 400))
    assert holds.sum() >= 2 and c0[holds].min() > c0[~holds].max() + 10


def test_unit_targets_follow_the_crop_and_its_speed_change():
    """Crop frame t gets the unit of the clean-audio MFCC frame nearest to its source centre
    start + (320 t + 200) * speed: the same re-timing as the phone labels, within half an MFCC hop."""
    import copy

    u = _fake_utt(16000 * 3, 4)
    u.units = np.arange(M.n_mfcc_frames(len(u.audio))).astype(np.int16)  # unit = MFCC frame index
    for p_speed, seed in ((0.0, 1), (1.0, 2), (1.0, 3)):
        aug = D.AugConfig(p_speed=p_speed, speed=(0.9, 1.1))
        rng = np.random.default_rng(seed)
        r = copy.deepcopy(rng)
        f = float(r.uniform(0.9, 1.1)) if r.random() < p_speed else 1.0
        start = int(r.integers(0, len(u.audio) - (int(np.ceil(16000 * f)) + 1) + 1))
        x, y, z = D.sample_crop(u, 16000, rng, aug, with_units=True)
        t = np.arange(n_frames(16000))
        centre = start + (320 * t + 200) * f
        assert z.shape == y.shape == t.shape
        assert np.abs(160 * z + 200 - centre).max() <= 80 + 1e-6
        assert np.array_equal(y, u.labels_at(np.round(centre).astype(np.int64)))
        if f == 1.0 and start % 160 == 0:
            assert np.array_equal(z, start // 160 + 2 * t)
    # past the end of the audio (zero padding): no target
    x, y, z = D.sample_crop(u, 16000 * 5, np.random.default_rng(0), None, with_units=True)
    assert z[-1] == M.IGNORE and (z[: n_frames(len(u.audio)) - 1] != M.IGNORE).all()


def test_mfcc_kmeans_fit_save_load_assign_round_trip(tmp_path):
    r = np.random.default_rng(0)
    centres = r.normal(0, 5, (6, 39))
    lab = r.integers(0, 6, 3000)
    feats = (centres[lab] + r.normal(0, 0.5, (3000, 39))).astype(np.float32)
    u = M.fit_units(feats, k=6, seed=0)
    a = u.assign_features(feats)
    # the 6 blobs are recovered: every fitted unit is one blob
    assert all(len(set(lab[a == k])) == 1 for k in range(6)) and len(set(a)) == 6
    p = u.save(tmp_path / "units.npy")
    raw = np.load(p, allow_pickle=False)
    assert raw.dtype == np.float32 and raw.shape == (6 + 3, 39)
    v = M.Units.load(p)
    assert v.k == 6 and v.frames == 3000 and np.array_equal(v.assign_features(feats), a)
    assert v.assign(_audio(16000)).shape == (M.n_mfcc_frames(16000),)
    bad = raw.copy()
    bad[-1, 3] = 320  # another hop
    np.save(tmp_path / "bad.npy", bad)
    with pytest.raises(ValueError):
        M.Units.load(tmp_path / "bad.npy")


def test_mfcc_kmeans_command_on_a_corpus(tmp_path, capsys):
    from adamesh_train.encoder.__main__ import main

    _fake_corpus(tmp_path / "c")
    out = tmp_path / "km" / "mfcc_kmeans8.npy"
    assert main(["mfcc-kmeans", "--corpus", str(tmp_path / "c"), "--out", str(out), "--frames", "500",
                 "--k", "8"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["frames_sampled"] == 500 and info["k"] == 8 and info["utterances"] == 4  # 3 train + 1 real
    assert M.Units.load(out).k == 8


def test_span_mask_statistics():
    rng = np.random.default_rng(0)
    t, p, span = 150, 0.08, 10
    m = D.span_mask(rng, 2000, t, p, span)
    # the masked fraction of HuBERT's scheme: about 1 - (1 - p) ** span, a bit less at the sequence edges
    assert 0.50 < m.mean() < 1 - (1 - p) ** span + 0.01
    runs = []
    for row in m:
        d = np.diff(np.r_[0, row.astype(np.int8), 0])
        runs += list(np.flatnonzero(d == -1) - np.flatnonzero(d == 1))
    runs = np.array(runs)
    assert runs.min() >= span and np.bincount(runs).argmax() == span
    assert not D.span_mask(rng, 4, 9, p, span).any() and not D.span_mask(rng, 4, t, 0.0, span).any()


def test_masked_unit_loss_decreases_on_a_tiny_batch():
    from dataclasses import replace

    from adamesh_train.encoder.train import masked_unit_loss

    torch.manual_seed(0)
    cfg = replace(TINY, n_units=8, unit_dim=16)
    model = StreamingHubert(cfg).train()
    x = np.stack([_audio(16000, 11), _audio(16000, 12) * np.linspace(0, 1, 16000, dtype=np.float32)])
    units = M.fit_units(np.concatenate([M.mfcc(a) for a in x]), k=8)
    t = n_frames(16000)
    z = torch.from_numpy(np.stack([D.Utt("u", "train", "v", a, np.zeros(1, np.int64), np.array([16000]),
                                         units.assign(a)).units_at(M.encoder_frame_positions(t)) for a in x]))
    x = torch.from_numpy(x)
    rng = np.random.default_rng(0)
    fixed = torch.from_numpy(D.span_mask(np.random.default_rng(1), 2, t, 0.08, 10))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)

    def masked_ce():
        model.eval()
        with torch.no_grad():
            return masked_unit_loss(model, model(x, fixed), z, fixed)[1]["masked"][0]

    before = masked_ce()
    for _ in range(20):
        model.train()
        m = torch.from_numpy(D.span_mask(rng, 2, t, 0.08, 10))
        loss, st = masked_unit_loss(model, model(x, m), z, m, unmasked_weight=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = masked_ce()
    assert after < 0.8 * before, (before, after)
    # the mask embedding is used and learned; without a mask the features are the plain ones
    assert model.hubert.masked_spec_embed.grad is not None
    with torch.no_grad():
        model.eval()
        assert torch.equal(model(x), model(x, torch.zeros_like(fixed)))
        assert not torch.allclose(model(x), model(x, fixed))


def test_training_with_masked_prediction_resumes_a_checkpoint_without_the_head(tmp_path):
    """A checkpoint made before the objective existed (no mask embedding / unit head in the state dict, a
    one-group optimizer) resumes with --mask-weight: the new parameters are initialised, the others loaded."""
    from adamesh_train.encoder.model import MASKED_PREDICTION_PARAMS
    from adamesh_train.encoder.train import load_checkpoint, train

    _fake_corpus(tmp_path / "c")
    ck = tmp_path / "ck"
    kw = dict(batch_size=2, crop_s=1.0, lr=1e-3, seed=0, threads=1, cfg=TINY, eval_every=100)
    train([tmp_path / "c"], ck, 2, **kw)
    st = torch.load(ck / "last.pt", weights_only=False)
    # make it an old checkpoint: no masked prediction parameters, their (empty) optimizer group gone
    st["model"] = {k: v for k, v in st["model"].items() if k not in MASKED_PREDICTION_PARAMS}
    st["opt"]["param_groups"] = st["opt"]["param_groups"][:1]
    st.pop("masked_prediction")
    torch.save(st, ck / "last.pt")
    old, _ = load_checkpoint(ck / "last.pt")  # the exporter's loader reads it too
    x = torch.from_numpy(_audio(8000))[None]
    units = M.fit_units(np.concatenate([M.mfcc(_audio(16000 * 2, i)) for i in range(3)]), k=TINY.n_units)
    units.save(tmp_path / "units.npy")
    train([tmp_path / "c"], ck, 4, mask_weight=1.0, units_path=tmp_path / "units.npy", **kw)
    text = (ck / "train_log.txt").read_text()
    assert "resumed from" in text and "initialised" in text and "masked unit CE" in text
    st2 = torch.load(ck / "last.pt", weights_only=False)
    assert st2["step"] == 4 and all(k in st2["model"] for k in MASKED_PREDICTION_PARAMS)
    assert len(st2["opt"]["param_groups"]) == 2 and st2["masked_prediction"]["weight"] == 1.0
    assert "unit_acc_masked" in text  # the final eval reports the masked prediction on val
    new, _ = load_checkpoint(ck / "last.pt")
    with torch.no_grad():
        assert not torch.equal(old(x), new(x))  # it trained on from the loaded weights
    # and a second resume of the new-format checkpoint works as well (here with the phone CE on a clean pass)
    train([tmp_path / "c"], ck, 5, mask_weight=1.0, units_path=tmp_path / "units.npy", phone_input="clean", **kw)
    st3 = torch.load(ck / "last.pt", weights_only=False)
    assert st3["step"] == 5
    # every change of objective is recorded with the step it started at (the model card reads it)
    hist = st3["objective_history"]
    assert [h[0] for h in hist] == [0, 2, 4], hist
    assert hist[0][1]["weight"] == 0.0 and hist[1][1]["weight"] == 1.0 and hist[2][1]["phone_input"] == "clean"
    # the scheduled switch (--clean-phone-from) trains through both phases in one run
    ck2 = tmp_path / "ck2"
    train([tmp_path / "c"], ck2, 3, mask_weight=1.0, units_path=tmp_path / "units.npy", clean_phone_from=2, **kw)
    st4 = torch.load(ck2 / "last.pt", weights_only=False)
    assert st4["step"] == 3 and st4["masked_prediction"]["clean_phone_from"] == 2


def test_export_is_unchanged_by_the_masked_prediction_parameters(tmp_path):
    """The ONNX file does not depend on the mask embedding or the unit head: changing them leaves it
    byte-identical, and none of them is an initializer of the graph."""
    import onnx

    torch.manual_seed(0)
    model = StreamingHubert(TINY).eval()
    torch.manual_seed(1)
    a = export_encoder(model, tmp_path / "a.onnx", "test-0")
    with torch.no_grad():
        model.hubert.masked_spec_embed.fill_(3.0)
        model.unit_proj.weight.mul_(-2.0)
        model.unit_emb.add_(1.0)
    names = [n for n, _ in model.named_parameters()]
    torch.manual_seed(1)
    b = export_encoder(model, tmp_path / "b.onnx", "test-0")
    assert a.read_bytes() == b.read_bytes()
    assert [n for n, _ in model.named_parameters()] == names  # the detached parameters are back, in order
    g = onnx.load(str(a)).graph
    shapes = {tuple(i.dims) for i in g.initializer}
    assert (TINY.n_units, TINY.unit_dim) not in shapes and (TINY.unit_dim, TINY.hidden) not in shapes
    assert not any("mask" in i.name or "unit" in i.name for i in g.initializer)
    x = _audio(16000, 5)
    with torch.no_grad():
        ref = model(torch.from_numpy(x)[None])[0].numpy()
    assert np.abs(run(ort_session(b), x) - ref).max() < 1e-4


# --- the streaming step graph (encoder/stream.py) ---------------------------------------------------------------
def _banded_copy(tiny, tmp_path) -> Path:
    """The TINY export with the band metadata a release carries (`attention_left`/`attention_right`)."""
    from adamesh_train.encoder.onnx_io import add_metadata

    _, path = tiny
    model = tmp_path / "enc.onnx"
    meta = read_metadata(path)
    model.write_bytes(path.read_bytes())
    add_metadata(model, {**meta, "attention_left": "3,2", "attention_right": "1,2"})
    return model


def test_stream_graph_equals_the_windowed_context_graph(tiny, tmp_path):
    """FIXTURE model (random weights, TINY: per-layer left (3, 2), right (1, 2)): the stream graph made from the
    exported encoder reproduces the runtime's windowed path (context graph on context + step + lookahead rows,
    cut at the rows there are) at every lookahead up to the contract's, from the start of the stream."""
    from adamesh_train.encoder.split import split
    from adamesh_train.encoder.stream import check, export_stream, run_stream

    model = _banded_copy(tiny, tmp_path)
    front, ctx, _ = split(model)
    out, rep = export_stream(model)
    assert out == tmp_path / "enc.stream.onnx"
    m = read_metadata(out)
    # state: 2 feature rows (kernel 3) + per layer keys and values of left + right frames and right input rows;
    # the output's tail = the contract's lookahead
    assert rep["rows"] == 2 + (2 * (3 + 1) + 1) + (2 * (2 + 2) + 2) and m["state_rows"] == str(rep["rows"])
    assert m["role"] == "speech_encoder_stream" and m["stream_lookahead"] == m["lookahead"] == "4"
    assert m["parent_sha256"] == read_metadata(ctx)["parent_sha256"] and m["context"] == "6"
    s = ort_session(out)
    assert [i.name for i in s.get_inputs()] == ["frame_features", "state", "past_frames"]
    assert s.get_inputs()[1].shape == [1, rep["rows"], 32] and s.get_inputs()[2].type == "tensor(int64)"
    feats = ort_session(front).run(["frame_features"], {"input_values": _audio(16000 * 2, 5)[None]})[0][0]
    res = check(out, ctx, feats, 6, lookaheads=(0, 1, 2, 3, 4), step=2)
    assert max(res.values()) < 1e-5, res
    res1 = check(out, ctx, feats, 6, lookaheads=(0, 4), step=1)
    assert max(res1.values()) < 1e-5, res1
    # Sensitivity: ignoring `past_frames` (treating the zero state as real frames) changes the first frames.
    rows = rep["rows"]
    a = run_stream(s, feats, rows, [6] + [2] * 10)
    d = feats.shape[1]
    y, _ = s.run(None, {"frame_features": feats[None, :6], "state": np.zeros((1, rows, d), np.float32),
                        "past_frames": np.array([100], np.int64)})
    assert np.abs(y[0] - a[0]).max() > 1e-3
    # And a state from the wrong frames changes the frames after it.
    st = np.random.default_rng(0).standard_normal((1, rows, d)).astype(np.float32)
    y2, _ = s.run(None, {"frame_features": feats[None, 6:8], "state": st, "past_frames": np.array([6], np.int64)})
    assert np.abs(y2[0] - a[1]).max() > 1e-3


def test_stream_export_cli_on_a_wav_folder(tiny, tmp_path, capsys):
    """`stream-export` writes the graph and checks it on WAVs (FIXTURE model, a synthetic 8 kHz WAV resampled)."""
    from adamesh_train.corpus.audio import wav_bytes
    from adamesh_train.encoder.__main__ import main
    from adamesh_train.encoder.split import split

    model = _banded_copy(tiny, tmp_path)
    split(model)
    (tmp_path / "wav").mkdir()
    (tmp_path / "wav/a.wav").write_bytes(wav_bytes(_audio(12000, 3)[::2], 8000))
    assert main(["stream-export", "--model", str(model), "--wav-dir", str(tmp_path / "wav"), "--int8",
                 "--bench-repeats", "12"]) == 0
    text = capsys.readouterr().out
    rep = json.loads(text[text.index("{"):])
    assert rep["wavs"]["files"] == 1 and rep["wavs"]["frames"] > 30
    assert max(v for k, v in rep["wavs"].items() if k.endswith("max_abs")) < 1e-5
    # the int8 variant: written beside it, same metadata plus the quantization, close to fp32 but not equal
    q = rep["int8"]
    assert q["file"] == str(tmp_path / "enc.stream.int8.onnx") and q["files"] == 1
    m = read_metadata(Path(q["file"]))
    assert m["role"] == "speech_encoder_stream" and "per-tensor" in m["quantization"]
    assert 0 < q["mean_rel_l2"] < 0.1 and q["kmeans_agreement"] is None
    assert rep["cost"]["stream_cpu_ms"] > 0 and rep["cost"]["context_cpu_ms"] > 0
