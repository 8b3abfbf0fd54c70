"""Synthetic talking-head corpus: multi-speaker TTS with exact phone timings, procedural ARKit-52 expression
and head-pose ground truth shaped by personas, and pocketsphinx-aligned real speech.

Run `python -m adamesh_train.corpus --help`; the format is documented in training/README.md.
"""
