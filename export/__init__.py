"""ONNX export of trained Graph-SIM models (extra ``train``)."""
