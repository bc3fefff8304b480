"""Torch training of Graph-SIM and its baselines (extra ``train``)."""

import graphsim.runtime  # noqa: F401  (turns onnxruntime telemetry off before anything loads it)
