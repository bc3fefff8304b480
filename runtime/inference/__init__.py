"""The onnxruntime predictor, its model metadata checks, and per-vehicle track history."""
