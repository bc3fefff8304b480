"""Torch training of Graph-SIM and its baselines (extra ``train``)."""
