"""Learned active-observation policies:
MAP, MTL, SSL-MAP, IBE-MAP, WMPL and the world-model family.

``config`` (LearnerConfig, VARIANTS, CONFIGS), ``networks`` (memory encoder, dual-branch dueling
Q, predictor), ``replay`` (prioritised sequence replay), ``aux_losses`` (world-model losses by
name), ``loop`` (``train``: the one training loop) and ``agent`` (``LearnedPolicy``).
"""
