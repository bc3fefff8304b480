"""Data tooling: SUMO simulator, dataset converters, benchmarks."""

import graphsim.runtime  # noqa: F401  (turns onnxruntime telemetry off before anything loads it)
