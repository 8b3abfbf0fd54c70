"""Pose adapter (AdaMesh Sec. 3.2): head-pose VQ-VAE, Pose GPT, semantic-aware pose style matrix retrieval.

    python -m adamesh_train.pose <train-vq|train-gpt|build-db|export|evaluate|golden|fixtures> --help
"""
