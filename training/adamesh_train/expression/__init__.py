"""Expression adapter (AdaMesh Sec. 3.1) with MoLoRA personalization: model, training, adaptation, profiles,
ONNX export. CLI: python -m adamesh_train.expression {pretrain,adapt,export,evaluate}."""
