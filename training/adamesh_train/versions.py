"""Versions of the shipped model files (models/, listed in models/manifest.toml; each file names its own in its
metadata `version`; models/*.md tell their history). The export and build commands default to these, so a rebuild
without --version names the files it replaces; tests/test_versions.py checks them against models/."""

SPEECH_ENCODER_VERSION = "2.0.0"   # models/speech_encoder.onnx
EXPRESSION_VERSION = "2.1.0"       # models/expression.onnx
POSE_VQ_VERSION = "1.0.0"          # models/pose_vq_encoder.onnx, pose_vq_decoder.onnx (unchanged since 1.0.0)
POSE_GPT_VERSION = "3.1.0"         # models/pose_gpt_step.onnx (3.0.0 weights; sampling 0.85 / top_k 192)
POSE_STYLES_VERSION = "3.0.0"      # models/pose_styles.amdb (rule pose_descriptor; 1.1.0 tensors kept)
