"""Personal profile files: versioned, checksummed, no pickle, no code.

The file is the project's container (adamesh_train/container.py: safetensors with checksums and the meta in
its `__metadata__`); this module keeps the profile names for the expression code.

Tensors of a profile made by `python -m adamesh_train.expression adapt`:
- `identity` f32 [I] (I = 128) and `style` f32 [S] (S = 128): the values to feed, as they are, to the
  `identity` [1, I] and `style` [1, S] inputs of the expression ONNX (the base models/expression.onnx *or* the
  profile's own `expression_model`). They are offsets from the base model's zero points (identity_ref /
  style_ref, the neutral training means stored inside the graph): zeros = the average neutral face.
- `style_sequence` f32 [T, 52]: the reference face track at 25 fps (ARKit order), for re-encoding / display.
- `expression_model` u8 [N]: the bytes of a complete ONNX file of the `expression` role with this profile's
  MoLoRA branches merged into the weights. It has the SAME inputs, outputs, metadata keys (context, lookahead,
  feature_dim, ...) and the SAME zero points as the base model, so the runtime loads it in place of the base
  expression model and still feeds `identity` / `style` from this profile. (Feeding zeros to it gives the
  adapted network's neutral-mean face, not the profile's.) Its metadata adds `profile` (the profile name) and
  `base_model_sha256`. It is byte-identical to `python -m adamesh_train.expression export --profile P` of the
  same checkpoint, version and description. Its initializers keep the base export's names, so the runtime also
  runs it one frame per call: it copies them into the bundle's step graph (models/expression.step.onnx,
  expression/step.py `with_parent_weights`); no step graph is stored in the profile.
- the MoLoRA tensors (`<layer>.lora.A<i>`, `.B<i>`, `.gate`, f32) or, for mode "full", `weights.<name>` (f32):
  for the Python toolkit (`export --profile`, `evaluate --profile`); the runtime does not need them.

`meta`: name, base_weights_sha256 (hash of the torch base weights, see personalize.weights_sha256),
base_model_sha256 (sha256 of the base ONNX file the profile was made for, or null when adapt was not given one),
encoder_sha256 (the speech encoder ONNX whose features were used), expression_model_sha256 (sha256 of the
`expression_model` bytes), the adaptation report (mode, ranks, steps, seconds, loss), identity_dim, style_dim, fps.
"""
from __future__ import annotations

from ..container import ContainerError as ProfileError
from ..container import read_container as read_profile
from ..container import write_container as write_profile

__all__ = ["ProfileError", "read_profile", "write_profile"]
