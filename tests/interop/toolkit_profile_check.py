"""Checks that the Python toolkit takes a profile `adamesh profile create` made. Run by tests/adapt_profile.rs:
`python toolkit_profile_check.py PROFILE MODELS_DIR`.

The toolkit (training/, not the binary) reads the profile, checks it was made for the bundled base weights
(`apply_profile` compares `base_weights_sha256` with its own hash of models/expression.weights.amdb), loads its
MoLoRA tensors into the base model and merges them. Its PyTorch prediction on fixed features must equal the
profile's embedded merged ONNX run by onnxruntime with the profile's identity / style (the runtime's way).
Prints {"max_abs_diff", "lora_tensors", "made_by"}.
"""

import json
import sys
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from adamesh_train.expression.evaluate import predict
from adamesh_train.expression.personalize import apply_profile
from adamesh_train.expression.profile import read_profile
from adamesh_train.expression.train import load_checkpoint


def main() -> int:
    profile, models = Path(sys.argv[1]), Path(sys.argv[2])
    torch.set_num_threads(1)
    base, _ = load_checkpoint(models / "expression.weights.amdb")
    i, s, meta, tensors = apply_profile(base, profile)
    lora = [k for k in tensors if ".lora." in k]
    if not lora:
        raise SystemExit(f"{profile}: no MoLoRA tensors")
    feats = np.random.default_rng(0).standard_normal((200, base.cfg.feature_dim)).astype(np.float32)
    ours = predict(base, feats, i, s)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(tensors["expression_model"].tobytes(), opts, providers=["CPUExecutionProvider"])
    t, _ = read_profile(profile)
    theirs = sess.run(None, {"features": feats[None], "identity": t["identity"].reshape(1, -1).astype(np.float32),
                             "style": t["style"].reshape(1, -1).astype(np.float32)})[0][0][: len(ours)]
    diff = float(np.abs(ours - theirs).max())
    print(json.dumps({"max_abs_diff": diff, "lora_tensors": len(lora),
                      "made_by": meta.get("adaptation", {}).get("made_by")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
