"""The shipped VQ encoder graph (pose_vq_encoder.onnx) run with onnxruntime, for the tools that need no training
checkpoint (retrieval study, database upgrade, evaluation of the shipped files)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from ..common import ort_session


class OnnxVQEncoder:
    """pose_vq_encoder.onnx: pose [T, 3] degrees -> latents [T / w, dz]."""

    def __init__(self, path):
        self.sess = ort_session(path)
        meta = self.sess.get_modelmeta().custom_metadata_map
        self.w = int(meta["frames_per_code"])
        self.dz = int(meta["latent_dim"])

    def __call__(self, pose: np.ndarray) -> np.ndarray:
        return self.sess.run(None, {"pose": np.ascontiguousarray(pose, np.float32)[None]})[0][0]


class OnnxVQ:
    """pose_vq_encoder.onnx with the interface of vq.PoseVQ that style.clip_latents uses (cfg.w, cfg.dz, encode)."""

    def __init__(self, path):
        self._enc = OnnxVQEncoder(path)
        self.cfg = SimpleNamespace(w=self._enc.w, dz=self._enc.dz)

    def encode(self, pose: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self._enc(pose[0].numpy()))[None]
