"""Speech encoder (issue 4): a streaming HuBERT (transformers' HubertModel with banded attention) trained here on
frame-level phone classification, exported to ONNX with the runtime's contract. See models/speech_encoder.md."""
