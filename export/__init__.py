"""ONNX export of trained Graph-SIM models (extra ``train``)."""

import graphsim.runtime  # noqa: F401  (turns onnxruntime telemetry off before anything loads it)
