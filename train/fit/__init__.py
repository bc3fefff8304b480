"""Fitting: the trainer, training runs on disk, ``graphsim train``."""
