"""Golden vectors of the speech encoder and the expression model for the Rust runtime's agreement tests
(tests/fixtures/golden/encoder_expression.amdb, the project's container format):

    audio f32 [S]            the first 4 s of assets/demo/demo.wav (16 kHz, int16 / 32768)
    features f32 [F, D]      models/speech_encoder.onnx in the runtime's windows (context = the model's, step 2,
                             lookahead 4 = 80 ms, the end padded with silence like EncoderStage::finish)
    blendshapes f32 [F/2, 52] models/expression.onnx on the whole feature sequence, identity/style zeros
                             (the neutral style; window-independent by its receptive field)

    python -m adamesh_train.golden --models models --out tests/fixtures/golden
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import ort_session, sha256_file
from .container import write_container
from .corpus.audio import read_wav
from .encoder.onnx_io import read_metadata, windowed

ROOT = Path(__file__).resolve().parents[2]


def make(models: Path, out: Path, seconds: float = 4.0, lookahead: int = 4) -> dict:
    x, sr = read_wav(ROOT / "assets/demo/demo.wav")
    if sr != 16000:
        raise SystemExit(f"demo.wav is {sr} Hz, expected 16000")
    audio = np.asarray(x[: int(16000 * seconds)], np.float32)
    enc_p, expr_p = models / "speech_encoder.onnx", models / "expression.onnx"
    em = read_metadata(enc_p)
    ctx = int(em["context"])
    enc = ort_session(enc_p)
    feats = windowed(lambda s: enc.run(["last_hidden_state"], {"input_values": s[None]})[0][0], audio, ctx, 2,
                     lookahead)
    ex = ort_session(expr_p)
    inputs = {"features": feats[None].astype(np.float32)}
    for i in ex.get_inputs():
        if i.name != "features":
            inputs[i.name] = np.zeros((1, int(i.shape[1])), np.float32)
    bs = ex.run(["blendshapes"], inputs)[0][0]
    sha = sha256_file
    out.mkdir(parents=True, exist_ok=True)
    path = out / "encoder_expression.amdb"
    write_container(path, {"audio": audio, "features": feats.astype(np.float32), "blendshapes": bs.astype(np.float32)},
                  {"source": "assets/demo/demo.wav", "seconds": seconds, "context": ctx, "step": 2,
                   "lookahead": lookahead, "speech_encoder_sha256": sha(enc_p), "expression_sha256": sha(expr_p)})
    return {"file": str(path), "bytes": path.stat().st_size, "features": list(feats.shape), "blendshapes": list(bs.shape)}


if __name__ == "__main__":  # python -m adamesh_train.golden = python -m adamesh_train golden
    from .__main__ import run

    run("golden")
