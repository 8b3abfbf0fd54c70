"""ONNX export (opset 17) of the pose adapter and its checks.

pose_vq_encoder.onnx  pose f32 [1, T, 3] degrees (T a multiple of frames_per_code) -> latents f32 [1, T / w, dz]
pose_vq_decoder.onnx  codes int64 [1, N] -> pose f32 [1, N w, 3] degrees; causal in codes: frames of code n depend
                      on codes [n - context_codes, n] only (decode the last context_codes + 1 codes, keep the last w
                      frames: equal to the full decode).
pose_gpt_step.onnx    code int64 [1, 1], position int64 [1], features f32 [1, 2w, 256], mel f32 [1, 2w, mel_bins],
                      style f32 [1, E], past_key / past_value f32 [L, H, C, Dh], past_length int64 [1]
                      -> logits f32 [1, K], present_key / present_value f32 [L, H, C, Dh]
                      (the cache rolled left by one, the new entry in the last slot; attention over the last
                      min(past_length + 1, C) slots of the present cache).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from ..common import ort_session, sha256_file, time_runs
from ..versions import POSE_GPT_VERSION, POSE_VQ_VERSION
from .data import shipped_encoder_sha
from .gpt import PoseGPT, StepExport, empty_cache, load_gpt
from .mel import mel_params
from .vq import PoseVQ, load_vq

# Sampling of a new export. 1.0.0-3.0.0 shipped 1.0 / 50 (top_k chosen on val CE in session 2); 3.1.0 ships
# 0.85 / 192 (the 64 least likely of the 256 codes dropped), chosen by `pose sampling-sweep` (models/pose.md)
# and written by `pose set-sampling`.
TEMPERATURE = 0.85
TOP_K = 192


def _set_meta(path, meta: dict, static: dict | None = None):
    m = onnx.load(str(path))
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, str(v)
    for inp in list(m.graph.input) + list(m.graph.output):
        if static and inp.name in static:
            dims = inp.type.tensor_type.shape.dim
            for d, val in zip(dims, static[inp.name]):
                if val is not None:
                    d.ClearField("dim_param")
                    d.dim_value = val
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def set_sampling(gpt_onnx: Path | str, temperature: float, top_k: int, version: str, selected_by: str) -> dict:
    """Rewrites the Pose GPT's sampling metadata (`temperature`, `top_k`, `version`, `sampling_selected_by`) of
    `gpt_onnx`; the graph and its weights stay as they are (checked). The new file goes through an exclusive
    temporary file beside it and an atomic rename. Returns the new metadata."""
    path = Path(gpt_onnx)
    if temperature < 0 or top_k < 0:
        raise ValueError(f"temperature {temperature} and top_k {top_k} must be >= 0")
    m = onnx.load(str(path))
    meta = {p.key: p.value for p in m.metadata_props}
    if meta.get("role") != "pose_gpt":
        raise ValueError(f"{path} is not a Pose GPT step graph (role {meta.get('role')!r})")
    before = [numpy_helper.to_array(t).tobytes() for t in m.graph.initializer]
    meta.update({"temperature": str(float(temperature)), "top_k": str(int(top_k)), "version": version,
                 "sampling_selected_by": selected_by})
    del m.metadata_props[:]
    for k, v in meta.items():
        p = m.metadata_props.add()
        p.key, p.value = k, v
    onnx.checker.check_model(m)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(m.SerializeToString())
        after = onnx.load(tmp)
        if [numpy_helper.to_array(t).tobytes() for t in after.graph.initializer] != before:
            raise RuntimeError("set-sampling changed the weights; nothing written")
        os.chmod(tmp, path.stat().st_mode & 0o777)  # mkstemp makes it 0600; keep the old file's mode
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return meta


class _Enc(torch.nn.Module):
    def __init__(self, vq):
        super().__init__()
        self.vq = vq

    def forward(self, pose):
        return self.vq.encode(pose)


class _Dec(torch.nn.Module):
    def __init__(self, vq):
        super().__init__()
        self.vq = vq

    def forward(self, codes):
        return self.vq.decode(codes)


def vq_meta(vq: PoseVQ, version: str, role: str) -> dict:
    c = vq.cfg
    return {"role": role, "version": version, "frame_rate": 25, "frames_per_code": c.w, "codebook_size": c.codebook_size,
            "latent_dim": c.dz, "context_codes": c.context_codes(), "pose_names": "pitch,yaw,roll",
            "pose_units": "degrees", "kernel": c.kernel}


def export_vq(vq: PoseVQ, out_dir: Path, version: str, prefix="pose", extra=None) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    vq.eval()
    w = vq.cfg.w
    enc_p, dec_p = out_dir / f"{prefix}_vq_encoder.onnx", out_dir / f"{prefix}_vq_decoder.onnx"
    torch.onnx.export(_Enc(vq), (torch.randn(1, 8 * w, 3),), str(enc_p), input_names=["pose"], output_names=["latents"],
                      dynamic_axes={"pose": {1: "frames"}, "latents": {1: "codes"}}, opset_version=17, dynamo=False)
    me = vq_meta(vq, version, "pose_vq_encoder")
    me.update(extra or {})
    _set_meta(enc_p, me, {"pose": [1, None, 3], "latents": [1, None, vq.cfg.dz]})
    torch.onnx.export(_Dec(vq), (torch.randint(0, vq.cfg.codebook_size, (1, 12)),), str(dec_p), input_names=["codes"],
                      output_names=["pose"], dynamic_axes={"codes": {1: "codes"}, "pose": {1: "frames"}},
                      opset_version=17, dynamo=False)
    md = vq_meta(vq, version, "pose_vq_decoder")
    md.update(extra or {})
    _set_meta(dec_p, md, {"codes": [1, None], "pose": [1, None, 3]})
    return {"encoder": me, "decoder": md}


def gpt_meta(gpt: PoseGPT, version: str, vq_sha: str | None, encoder_sha=None) -> dict:
    """encoder_sha: the speech encoder whose features it was trained on (None: the shipped one; "": none, for
    random-weight fixtures, which the runtime then pairs with any encoder of the right width)."""
    if encoder_sha is None:
        encoder_sha = shipped_encoder_sha()
    c = gpt.cfg
    m = {"role": "pose_gpt", "version": version, "frame_rate": 25, "input_rate": 50, "frames_per_code": c.w,
         "codebook_size": c.codebook_size, "bos_id": c.bos_id, "max_context": c.max_context, "layers": c.layers,
         "heads": c.heads, "head_dim": c.head_dim, "d_model": c.d, "feature_dim": c.feat_dim, "style_dim": c.style_dim,
         "audio_window_frames": 2 * c.w, "audio_window": "encoder/mel frames [2(n-1)w, 2nw) for token n, zeros for n=0",
         "position": "rotary, half-split, base 10000, absolute token index", "rope_base": c.rope_base,
         "temperature": TEMPERATURE, "top_k": TOP_K, "encoder_sha256": encoder_sha, "variant": c.variant,
         "n_styles": c.n_styles}
    if c.style_input != "onehot":  # 3.0.0: the style MLP read the persona's pose descriptor in training
        m["style_input"] = c.style_input
    if not encoder_sha:
        del m["encoder_sha256"]
    if vq_sha:
        m["vq_sha256"] = vq_sha
    m.update(mel_params(c.mel_bins))
    return m


def export_gpt(gpt: PoseGPT, path: Path, version: str, vq_sha=None, extra=None, encoder_sha=None) -> dict:
    gpt.eval()
    c = gpt.cfg
    pk, pv = empty_cache(c)
    args = (torch.tensor([[3]]), torch.tensor([5]), torch.randn(1, 2 * c.w, c.feat_dim), torch.randn(1, 2 * c.w, c.mel_bins),
            torch.randn(1, c.style_dim), pk, pv, torch.tensor([5]))
    names = ["code", "position", "features", "mel", "style", "past_key", "past_value", "past_length"]
    torch.onnx.export(StepExport(gpt), args, str(path), input_names=names,
                      output_names=["logits", "present_key", "present_value"], opset_version=17, dynamo=False)
    meta = gpt_meta(gpt, version, vq_sha, encoder_sha)
    meta.update(extra or {})
    _set_meta(path, meta)
    return meta


def ort_rollout(sess, meta, features_w, mel_w, style, codes_in, zero_cache=None):
    """Teacher-forced rollout of the step graph: features_w/mel_w [N, 2w, .] (already shifted: token n's window),
    codes_in [N] (the previous codes, codes_in[0] = bos). Returns logits [N, K]."""
    L, H, C, Dh = (int(meta[k]) for k in ("layers", "heads", "max_context", "head_dim"))
    pk = np.zeros((L, H, C, Dh), np.float32)
    pv = pk.copy()
    plen, out = 0, []
    for n in range(len(codes_in)):
        lo, pk, pv = sess.run(None, {"code": np.array([[codes_in[n]]], np.int64), "position": np.array([n], np.int64),
                                     "features": features_w[n][None].astype(np.float32),
                                     "mel": mel_w[n][None].astype(np.float32), "style": style.reshape(1, -1).astype(np.float32),
                                     "past_key": pk, "past_value": pv, "past_length": np.array([plen], np.int64)})
        plen = min(plen + 1, C)
        out.append(lo[0])
    return np.stack(out)


def time_step(path, runs=300) -> dict:
    sess = ort_session(path)
    meta = sess.get_modelmeta().custom_metadata_map
    L, H, C, Dh = (int(meta[k]) for k in ("layers", "heads", "max_context", "head_dim"))
    w2, mb, E = int(meta["audio_window_frames"]), int(meta["mel_bins"]), int(meta["style_dim"])
    rng = np.random.default_rng(0)
    feed = {"code": np.array([[1]], np.int64), "position": np.array([100], np.int64),
            "features": rng.standard_normal((1, w2, int(meta["feature_dim"]))).astype(np.float32),
            "mel": rng.standard_normal((1, w2, mb)).astype(np.float32), "style": np.zeros((1, E), np.float32),
            "past_key": rng.standard_normal((L, H, C, Dh)).astype(np.float32),
            "past_value": rng.standard_normal((L, H, C, Dh)).astype(np.float32), "past_length": np.array([C], np.int64)}
    ts = time_runs(sess, feed, runs, warmup=20)
    return {"median_ms": float(np.median(ts)), "p90_ms": float(np.percentile(ts, 90)), "min_ms": float(ts.min())}


def time_decoder(path, n_codes, runs=300) -> dict:
    sess = ort_session(path)
    ts = time_runs(sess, {"codes": np.zeros((1, n_codes), np.int64)}, runs, warmup=20)
    return {"codes": n_codes, "median_ms": float(np.median(ts)), "p90_ms": float(np.percentile(ts, 90))}


def export_gpt_only(gpt_path, out: Path, version: str) -> dict:
    """Re-exports only pose_gpt_step.onnx (e.g. retrained on a new speech encoder's features), keeping the shipped
    VQ files byte-identical: the GPT's vq_sha256 is the VQ checkpoint sha recorded in the shipped VQ decoder."""
    dec = onnx.load(str(out / "pose_vq_decoder.onnx"))
    vq_sha = {p.key: p.value for p in dec.metadata_props}.get("vq_checkpoint_sha256")
    gpt = load_gpt(gpt_path)
    res = {"gpt": export_gpt(gpt, out / "pose_gpt_step.onnx", version, vq_sha=vq_sha,
                             extra={"gpt_checkpoint_sha256": sha256_file(gpt_path)})}
    res["step_time_1thread"] = time_step(out / "pose_gpt_step.onnx")
    return res


def export_all(vq_path, gpt_path, out: Path, version=POSE_GPT_VERSION, vq_version=POSE_VQ_VERSION) -> dict:
    """Exports the VQ files (version `vq_version`) and the GPT step graph (version `version`) into `out`."""
    vq, gpt = load_vq(vq_path), load_gpt(gpt_path)
    vq_sha = sha256_file(vq_path)
    res = export_vq(vq, out, vq_version, extra={"vq_checkpoint_sha256": vq_sha})
    res["gpt"] = export_gpt(gpt, out / "pose_gpt_step.onnx", version, vq_sha=vq_sha)
    res["step_time_1thread"] = time_step(out / "pose_gpt_step.onnx")
    res["decoder_time_1thread"] = time_decoder(out / "pose_vq_decoder.onnx", vq.cfg.context_codes() + 1)
    return res
