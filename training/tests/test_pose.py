"""Pose adapter: mel definition, VQ decoder causality, rolled-cache step graph == full forward (past max_context),
style matrix / retrieval rule, fixtures and golden files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from adamesh_train.common import ort_session
from adamesh_train.container import read_container
from adamesh_train.pose import mel as M
from adamesh_train.pose.export import export_gpt, export_vq, ort_rollout
from adamesh_train.pose.gpt import GPTConfig, PoseGPT, generate
from adamesh_train.pose.style import distance, latent_labels, retrieve, style_matrix
from adamesh_train.pose.vq import PoseVQ, VQConfig

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = ROOT / "tests" / "fixtures" / "golden"


def test_mel_matches_direct_definition():
    rng = np.random.default_rng(0)
    x = (0.3 * rng.standard_normal(400 + 320 * 3 + 17)).astype(np.float32)
    m = M.log_mel(x)
    assert m.shape == (4, M.N_MELS) and M.n_frames(399) == 0 and M.n_frames(400) == 1
    # direct DFT and explicit triangles, frame 2
    t = 2
    fr = x[320 * t: 320 * t + 400].astype(np.float64) * (0.5 - 0.5 * np.cos(2 * np.pi * np.arange(400) / 400))
    k = np.arange(257)
    dft = (fr[None, :] * np.exp(-2j * np.pi * k[:, None] * np.arange(400)[None] / 512)).sum(1)
    p = np.abs(dft) ** 2
    mel = lambda f: 2595 * np.log10(1 + f / 700)  # noqa: E731
    pts = 700 * (10 ** (np.linspace(0, mel(8000), M.N_MELS + 2) / 2595) - 1)
    fk = k * 16000 / 512
    ref = []
    for j in range(M.N_MELS):
        wgt = np.maximum(0, np.minimum((fk - pts[j]) / (pts[j + 1] - pts[j]), (pts[j + 2] - fk) / (pts[j + 2] - pts[j + 1])))
        ref.append(np.log(max((wgt * p).sum(), 1e-10)))
    np.testing.assert_allclose(m[t], np.array(ref), atol=1e-4)
    assert np.all(M.log_mel(np.zeros(800)) == np.float32(np.log(1e-10)))


def test_vq_decoder_causal_in_codes_and_window_exact(tmp_path):
    torch.manual_seed(0)
    cfg = VQConfig(w=4, dz=8, codebook_size=16, channels=16)
    vq = PoseVQ(cfg).eval()
    ctx = cfg.context_codes()
    codes = torch.randint(0, 16, (1, 30))
    with torch.no_grad():
        full = vq.decode(codes)
        c2 = codes.clone()
        c2[0, 20:] = (c2[0, 20:] + 1) % 16
        assert torch.equal(vq.decode(c2)[0, :80], full[0, :80])  # frames of codes < 20 unchanged
    export_vq(vq, tmp_path, "t")
    dec = ort_session(tmp_path / "pose_vq_decoder.onnx")
    enc = ort_session(tmp_path / "pose_vq_encoder.onnx")
    meta = dec.get_modelmeta().custom_metadata_map
    assert int(meta["context_codes"]) == ctx and meta["role"] == "pose_vq_decoder" and meta["frame_rate"] == "25"
    y = dec.run(None, {"codes": codes.numpy()})[0]
    np.testing.assert_allclose(y, full.numpy(), atol=1e-4)
    for n in range(ctx, 30):
        yw = dec.run(None, {"codes": codes[:, n - ctx:n + 1].numpy()})[0][0, -4:]
        np.testing.assert_allclose(yw, y[0, 4 * n:4 * n + 4], atol=1e-4)
    lat = enc.run(None, {"pose": np.random.default_rng(0).standard_normal((1, 24, 3)).astype(np.float32)})[0]
    assert lat.shape == (1, 6, 8)


def test_gpt_step_graph_equals_full_forward_past_max_context(tmp_path):
    torch.manual_seed(0)
    cfg = GPTConfig(codebook_size=16, n_styles=5, style_dim=8, d=32, layers=2, heads=2, max_context=6, frame_dim=16,
                    dropout=0.0)
    m = PoseGPT(cfg, np.random.default_rng(1).standard_normal(40), np.full(40, 2.0)).eval()
    N = 20  # > 3 x max_context: the cache rolls
    prev = torch.randint(0, 16, (1, N))
    prev[0, 0] = cfg.bos_id
    f, mel = torch.randn(1, N, 8, 256), torch.randn(1, N, 8, 40)
    with torch.no_grad():
        st = m.style_embedding(torch.tensor([3]))
        full = m(prev, f, mel, st)[0].numpy()
    export_gpt(m, tmp_path / "step.onnx", "t")
    s = ort_session(tmp_path / "step.onnx")
    meta = s.get_modelmeta().custom_metadata_map
    for k in ("bos_id", "max_context", "layers", "heads", "head_dim", "mel_bins", "mel_n_fft", "mel_hop", "mel_win",
              "mel_fmin", "mel_fmax", "mel_log_floor", "temperature", "top_k", "encoder_sha256", "frames_per_code"):
        assert k in meta, k
    lo = ort_rollout(s, meta, f[0].numpy(), mel[0].numpy(), st.numpy(), prev[0].numpy())
    np.testing.assert_allclose(lo, full, atol=2e-4)
    # torch generate (the runtime's procedure) is deterministic for a seed
    feats = np.random.default_rng(2).standard_normal((8 * 10, 256)).astype(np.float32)
    mels = np.random.default_rng(3).standard_normal((8 * 10, 40)).astype(np.float32)
    a = generate(m, feats, mels, st[0].numpy(), seed=5)
    b = generate(m, feats, mels, st[0].numpy(), seed=5)
    assert np.array_equal(a, b) and a.shape == (10,)


def test_style_matrix_and_retrieval_rule():
    # mode labels, ties -> lowest id
    fr = np.array([5, 5, 7, 7, 7, 1, 1, 1, 3, 3, 4, 4, 9, 9, 2, 2])  # w = 4 -> 2 codes of 8 frames
    assert latent_labels(fr, 2, 4).tolist() == [1, 2]  # code 0: 7 and 1 tie (3 each) -> 1
    z = np.arange(12, dtype=np.float32).reshape(4, 3)
    c, v, n = style_matrix(z, np.array([3, 1, 3, 8]))
    assert c.tolist() == [1, 3, 8] and n.tolist() == [1, 2, 1]
    np.testing.assert_allclose(v[1], (z[0] + z[2]) / 2)
    db = {"offsets": np.array([0, 2, 4, 5]), "clusters": np.array([1, 3, 3, 8, 100]),
          "vectors": np.array([[0, 0, 0], [0, 0, 0], [6, 7, 8], [9, 10, 11], [0, 0, 0]], np.float32),
          "counts": np.ones(5, np.int64)}
    # entry 0: common {1, 3}; entry 1: common {3, 8} exact; entry 2: no common cluster -> inf
    # entry 1: cluster 3 row (3,4,5) vs (6,7,8) -> 9, cluster 8 exact -> 0; mean 4.5. entry 0: (12 + 12) / 2 = 12
    assert distance(c, v, db["clusters"][2:4], db["vectors"][2:4]) == pytest.approx(4.5)
    assert distance(c, v, db["clusters"][0:2], db["vectors"][0:2]) == pytest.approx(12.0)
    i, d = retrieve(db, c, v, n)
    assert i == 1 and np.isinf(d[2])
    # fallback when nothing is shared: L1 of the mean latents
    i2, d2 = retrieve(db, np.array([200]), np.array([[0.1, 0, 0]], np.float32), np.array([1]))
    assert np.isinf(d2).all() and i2 == 0  # entries 0 and 2 both have mean 0: tie -> lowest index


def test_dynamics_and_combined_rule():
    """Database 1.1.0 rule `matrix+dynamics` (style.py steps 7-8; the Rust unit test uses the same numbers)."""
    from adamesh_train.pose.style import combined_scores, dynamics, retrieve_combined

    d = dynamics([np.array([[0.0], [2.0], [1.0]], np.float32)])
    np.testing.assert_allclose(d, [np.sqrt(2 / 3), 1.5])
    # two clips: std over the pooled latents, deltas only within a clip (0 -> 10 is not a delta)
    d2 = dynamics([np.array([[0.0], [1.0]]), np.array([[10.0], [12.0]])])
    np.testing.assert_allclose(d2, [np.std([0, 1, 10, 12]), 1.5])
    assert dynamics([np.array([[4.0, 5.0]])]).tolist() == [0, 0, 0, 0]
    s = combined_scores(np.array([1.0, 2.0, 4.0]), np.array([1.0, np.inf, 3.0]))
    np.testing.assert_allclose(s[[0, 2]], [1.0, 3.5])
    assert np.isinf(s[1])
    np.testing.assert_allclose(combined_scores(np.array([1.0, 3.0]), np.array([np.inf, np.inf])), [0.5, 1.5])
    db = {"offsets": np.array([0, 1, 2, 3]), "clusters": np.array([1, 1, 1]), "counts": np.ones(3, np.int64),
          "vectors": np.array([[0.0], [0.05], [0.1]], np.float32),
          "dynamics": np.array([[15.0, 15.0], [0.0, 0.0], [10.0, 10.0]], np.float32)}
    # matrix alone: entry 0 (distances 0, 0.05, 0.1). Combined, query dynamics [0, 0]: a = [30, 0, 20] / 20,
    # b = [0, 0.05, 0.1] / 0.05 -> scores [1.5, 1, 3] -> entry 1
    assert retrieve(db, np.array([1]), np.array([[0.0]], np.float32), np.array([1]))[0] == 0
    i, sc = retrieve_combined(db, np.array([1]), np.array([[0.0]], np.float32), np.array([1]), np.zeros(2))
    assert i == 1
    np.testing.assert_allclose(sc, [1.5, 1.0, 3.0], rtol=1e-6)


def test_pose_descriptor_follows_its_definition():
    """descriptor.py (the Rust unit test in src/pose/descriptor.rs uses the same clip)."""
    from adamesh_train.pose.descriptor import EPS, pose_descriptor, robust_scale

    t = np.arange(50)
    clip = np.stack([np.zeros(50), 5.0 + np.where(t % 2 == 0, 1.0, -1.0), np.zeros(50)], 1)
    d, m = pose_descriptor([clip])
    ln = lambda x: np.log(x + EPS)  # noqa: E731
    np.testing.assert_allclose(d[[1, 0, 4, 7, 10, 13]], [ln(1), ln(0), ln(np.sqrt(4 - 4 / 49**2)), ln(1 / 25), ln(2), ln(1)],
                               atol=1e-12)
    # (49 differences: 25 of -2, 24 of +2)
    np.testing.assert_allclose(m, [0, 5, 0])
    # clips are centred on their own means: an offset clip adds nothing to the motion values
    d2, m2 = pose_descriptor([clip, clip + 10.0])
    np.testing.assert_allclose(d2, d, atol=1e-12)
    np.testing.assert_allclose(m2, [5, 10, 5])  # the mean pose is over all pooled frames
    # concatenated, the two jump once (10 deg): cut there, the same as apart
    d3, m3 = pose_descriptor([np.concatenate([clip, clip + 10.0])])
    np.testing.assert_allclose(d3, d2, atol=1e-12)
    np.testing.assert_allclose(m3, m2)
    c, sc = robust_scale(np.array([[0.0, 1.0], [1.0, 1.0], [3.0, 1.0]]))
    np.testing.assert_allclose(c, [1.0, 1.0])
    np.testing.assert_allclose(sc, [1.4826, 1e-9])
    with pytest.raises(ValueError):
        pose_descriptor([np.zeros((0, 3))])


def test_pose_descriptor_rule():
    """Database 3.0.0 rule `pose_descriptor` (style.py steps 9-11)."""
    from adamesh_train.pose.style import descriptor_scores, retrieve_descriptor

    db = {"offsets": np.array([0, 1, 2, 3, 4]), "clusters": np.array([1, 1, 1, 1]), "counts": np.ones(4, np.int64),
          "vectors": np.array([[0.0], [0.05], [0.1], [0.0]], np.float32),
          "descriptor": np.stack([np.zeros(15), np.full(15, 1.0), np.full(15, 3.0), np.full(15, 0.4)]).astype(np.float32),
          "mean_pose": np.array([[9.0, 9, 9], [0, 0, 0], [0, 0, 0], [0, 0, 0]], np.float32),
          "descriptor_scale": np.concatenate([np.full(15, 2.0), np.full(3, 3.0)]).astype(np.float32),
          "descriptor_weights": np.array([0.0, 0.0], np.float32), "family": np.array([0, 0, 0, 1])}
    q, qm = np.full(15, 0.5), np.zeros(3)
    qc, qv, qn = np.array([1]), np.array([[0.0]], np.float32), np.array([1])
    # a = [0.25, 0.25, 1.25, 0.05]: the nearest entry is 3, family 1, its only member
    i, sc = retrieve_descriptor(db, qc, qv, qn, q, qm)
    assert i == 3
    np.testing.assert_allclose(sc, [0.25, 0.25, 1.25, 0.05], rtol=1e-6)
    db["family"] = np.array([0, 0, 0, 0])
    assert retrieve_descriptor(db, qc, qv, qn, q, qm)[0] == 3
    # family 0 for the entries 0-2 (nearest: entry 0 on the tie with 1); entry 3 (family 1) is no candidate
    db["family"] = np.array([0, 0, 0, 1])
    db["descriptor"][3] = 5.0
    assert retrieve_descriptor(db, qc, qv, qn, q, qm)[0] == 0
    # + 0.5 x mean pose [3, 0, 0, 0] -> [1.75, 0.25, 1.25, .] -> entry 1
    db["descriptor_weights"] = np.array([0.5, 0.0], np.float32)
    assert retrieve_descriptor(db, qc, qv, qn, q, qm)[0] == 1
    # + 1 x matrix distances [0, 0.05, 0.1, 0] / median 0.025 -> [1.75, 2.25, 5.25, .] -> entry 0
    db["descriptor_weights"] = np.array([0.5, 1.0], np.float32)
    i, sc = retrieve_descriptor(db, qc, qv, qn, q, qm)
    assert i == 0
    np.testing.assert_allclose(sc[:3], [1.75, 2.25, 5.25], rtol=1e-6)
    # an entry without a common cluster is +inf under the matrix term
    s2 = descriptor_scores(db, q, qm, np.array([np.inf, 0.05, 0.05, 0.05]))
    assert np.isinf(s2[0])
    np.testing.assert_allclose(s2[1:3], [1.25, 2.25])


def test_uncached_features_name_the_command_that_builds_them(tmp_path):
    """A fresh corpus has no cached encoder features: load_items stops with the cache-features command (it used to
    return nothing and fail later in np.stack); ensure_features is what evaluate-onnx runs first."""
    import json

    from adamesh_train.pose.data import cache_command, load_items

    row = {"id": "train-pn000-000", "split": "train", "persona": "pn000", "wav": "wav/x.wav", "npz": "arrays/x.npz",
           "n_samples": 16000}
    (tmp_path / "manifest.jsonl").write_text(json.dumps(row) + "\n")
    with pytest.raises(SystemExit, match="cache-features --encoder models/speech_encoder.onnx --splits train"):
        load_items(tmp_path, ["train"], 4, tmp_path / "features", mel_cache=None, encoder_sha="0" * 64)
    assert cache_command(["train", "val"]).endswith("--splits train,val")


def test_gpt_descriptor_style_input():
    """style_input "descriptor": the style MLP reads the persona's normalised descriptor row (noise only in
    training), so style_embedding stays what the ONNX `style` input takes."""
    cfg = GPTConfig(d=32, layers=1, heads=2, n_styles=3, style_dim=8, feat_dim=4, mel_bins=5, max_context=4,
                    style_input="descriptor", desc_dim=18, style_noise=0.5)
    m = PoseGPT(cfg)
    m.style_table.copy_(torch.randn(3, 18))
    m.eval()
    e = m.style_embedding(torch.tensor([0, 2]))
    assert e.shape == (2, 8)
    torch.testing.assert_close(e[1], m.style_mlp(m.style_table[2]))
    m.train()
    assert not torch.allclose(m.style_embedding(torch.tensor([2]))[0], e[1])


def test_vq_recovered_from_its_onnx_files_is_the_same_model(tmp_path):
    """vq_from_onnx (for retraining Pose GPT when only the shipped VQ files are left): same config and weights,
    the folded phase embedding included (made non-zero here so that a wrong fold would show)."""
    from adamesh_train.pose.vq import vq_from_onnx
    torch.manual_seed(3)
    vq = PoseVQ(VQConfig(w=4, dz=8, codebook_size=16, channels=24), np.array([1.0, -2.0, 0.5]), np.full(3, 4.0)).eval()
    with torch.no_grad():
        vq.phase.normal_()
    export_vq(vq, tmp_path, "0.0.1")
    r = vq_from_onnx(tmp_path / "pose_vq_encoder.onnx", tmp_path / "pose_vq_decoder.onnx")
    assert r.cfg == vq.cfg
    for k, v in vq.state_dict().items():
        if k not in ("cluster_size", "embed_avg"):  # training-only EMA state, not in the graphs
            assert torch.equal(r.state_dict()[k], v), k
    codes = torch.randint(0, 16, (1, 20))
    pose = torch.randn(1, 32, 3) * 5
    with torch.no_grad():
        assert torch.equal(r.decode(codes), vq.decode(codes))
        assert torch.equal(r.encode(pose), vq.encode(pose))


def test_vq_recovery_checks_the_shipped_files(tmp_path):
    from adamesh_train.pose.vq import load_vq, recover_vq_checkpoint
    out = tmp_path / "vq.pt"
    rep = recover_vq_checkpoint(ROOT / "models" / "pose_vq_encoder.onnx", ROOT / "models" / "pose_vq_decoder.onnx",
                                out)
    assert rep["encoder_max_abs_diff"] < 1e-4 and rep["decoder_max_abs_diff"] < 1e-4
    assert load_vq(out).cfg.codebook_size == 256


def test_fixtures(tmp_path):
    from adamesh_train.pose.fixtures import make_pose_fixtures
    info = make_pose_fixtures(tmp_path)
    assert set(info) == {"fixture_pose_vq_encoder.onnx", "fixture_pose_vq_decoder.onnx", "fixture_pose_gpt_step.onnx",
                         "fixture_pose_styles.amdb"}
    s = ort_session(tmp_path / "fixture_pose_gpt_step.onnx")
    assert [i.name for i in s.get_inputs()] == ["code", "position", "features", "mel", "style", "past_key",
                                                "past_value", "past_length"]
    assert [o.name for o in s.get_outputs()] == ["logits", "present_key", "present_value"]
    meta = s.get_modelmeta().custom_metadata_map
    assert meta["role"] == "pose_gpt" and meta["fixture"] == "true"
    t, m = read_container(tmp_path / "fixture_pose_styles.amdb")
    assert t["embeddings"].shape == (4, int(meta["style_dim"])) and t["offsets"][-1] == t["clusters"].shape[0]
    committed = ROOT / "tests" / "fixtures" / "models" / "fixture_pose_gpt_step.onnx"
    if committed.exists():  # the committed fixtures are what make_pose_fixtures writes
        assert committed.read_bytes() == (tmp_path / "fixture_pose_gpt_step.onnx").read_bytes()


@pytest.mark.skipif(not (GOLDEN / "pose_mel.amdb").exists(), reason="golden files not generated")
def test_golden_files_consistent():
    t, meta = read_container(GOLDEN / "pose_mel.amdb")
    np.testing.assert_allclose(M.log_mel(t["audio"], int(meta["mel_bins"])), t["mel"], atol=1e-5)
    g, gm = read_container(GOLDEN / "pose_gpt.amdb")
    assert g["codes"].shape[0] > int(gm["max_context"])
    assert np.array_equal(g["logits"].argmax(1), g["codes"])
    v, vm = read_container(GOLDEN / "pose_vq.amdb")
    ctx, w = int(vm["context_codes"]), int(vm["frames_per_code"])
    np.testing.assert_allclose(v["dec_window_pose"].reshape(-1, 3), v["dec_pose"][0, ctx * w:], atol=1e-4)
    r, _ = read_container(GOLDEN / "pose_retrieval.amdb")
    if "descriptor_scores" in r:  # rule pose_descriptor: the family of the nearest descriptor, then its best entry
        from adamesh_train.pose.style import descriptor_distances

        db, _ = read_container(ROOT / "models" / "pose_styles.amdb")
        fam = db["family"][int(np.argmin(descriptor_distances(db, r["descriptor"])))]
        cand = np.flatnonzero(db["family"] == fam)
        assert int(r["retrieved"][0]) == int(cand[np.argmin(r["descriptor_scores"][cand])])
    else:
        by = r["scores"] if "scores" in r else np.where(np.isfinite(r["distances"]), r["distances"], np.inf)
        assert int(r["retrieved"][0]) == int(np.argmin(by))
    assert sum(p.stat().st_size for p in GOLDEN.glob("pose_*.amdb")) < 2_000_000


def test_onnx_rollout_on_the_fixture_step_graph():
    """evaluate_onnx.rollout: one code per token, within the codebook, repeatable for a seed."""
    from adamesh_train.pose.evaluate_onnx import rollout

    sess = ort_session(ROOT / "tests" / "fixtures" / "models" / "fixture_pose_gpt_step.onnx")
    meta = sess.get_modelmeta().custom_metadata_map
    w2, n_tok = int(meta["audio_window_frames"]), 11  # more tokens than the fixture's max_context (8)
    rng = np.random.default_rng(0)
    f = rng.standard_normal((w2 * n_tok, int(meta["feature_dim"]))).astype(np.float32)
    m = rng.standard_normal((w2 * n_tok, int(meta["mel_bins"]))).astype(np.float32)
    st = np.zeros(int(meta["style_dim"]), np.float32)
    a = rollout(sess, meta, f, m, st, 1.0, 5, seed=3)
    b = rollout(sess, meta, f, m, st, 1.0, 5, seed=3)
    assert a.shape == (n_tok,) and np.array_equal(a, b)
    assert a.min() >= 0 and a.max() < int(meta["codebook_size"])


def test_set_sampling_rewrites_only_the_sampling_metadata(tmp_path):
    """pose set-sampling: temperature / top_k / version change, the graph's weights and the other metadata do not,
    the file keeps its mode; a file that is not a Pose GPT is refused and left as it was."""
    import onnx
    from onnx import numpy_helper

    from adamesh_train.pose.export import set_sampling

    src = ROOT / "tests" / "fixtures" / "models" / "fixture_pose_gpt_step.onnx"
    p = tmp_path / "gpt.onnx"
    p.write_bytes(src.read_bytes())
    p.chmod(0o644)
    before = onnx.load(str(p))
    meta0 = {m.key: m.value for m in before.metadata_props}
    meta = set_sampling(p, 0.85, 192, "9.9.9", "a test")
    after = onnx.load(str(p))
    meta1 = {m.key: m.value for m in after.metadata_props}
    assert meta1 == meta
    assert (meta1["temperature"], meta1["top_k"], meta1["version"]) == ("0.85", "192", "9.9.9")
    assert meta1["sampling_selected_by"] == "a test"
    assert {k: v for k, v in meta1.items() if k not in ("temperature", "top_k", "version", "sampling_selected_by")} \
        == {k: v for k, v in meta0.items() if k not in ("temperature", "top_k", "version")}
    assert [numpy_helper.to_array(t).tobytes() for t in after.graph.initializer] == \
        [numpy_helper.to_array(t).tobytes() for t in before.graph.initializer]
    assert p.stat().st_mode & 0o777 == 0o644
    assert [x.name for x in tmp_path.iterdir()] == ["gpt.onnx"]  # no temporary file left
    sess = ort_session(p)  # still runs, and onnxruntime reads the new sampling
    assert sess.get_modelmeta().custom_metadata_map["top_k"] == "192"
    vq = tmp_path / "vq.onnx"
    vq.write_bytes((ROOT / "tests" / "fixtures" / "models" / "fixture_pose_vq_decoder.onnx").read_bytes())
    old = vq.read_bytes()
    with pytest.raises(ValueError, match="not a Pose GPT"):
        set_sampling(vq, 0.85, 192, "9.9.9", "a test")
    assert vq.read_bytes() == old
    with pytest.raises(ValueError, match=">= 0"):
        set_sampling(p, -1.0, 5, "9.9.9", "a test")


def test_sampling_sweep_configs_parse_or_fail_loudly():
    from adamesh_train.pose.evaluate_onnx import parse_sampling_configs

    assert parse_sampling_configs("1.0:50, 0.85:192,0.9") == [(1.0, 50), (0.85, 192), (0.9, 0)]
    for bad in ("0.85:x", "hot:5", "0.85:192,", "-1:5", "nan:5", "0.9:-3"):
        with pytest.raises(ValueError, match="sampling config"):
            parse_sampling_configs(bad)
