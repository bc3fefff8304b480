"""Evaluation: metrics, evaluating runs and ONNX models, the paper's tables, ``graphsim eval``."""
