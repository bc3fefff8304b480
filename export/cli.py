"""``graphsim export RUN -o model.onnx``: a training run to an ONNX model for the runtime."""

from __future__ import annotations

import argparse
import json

from graphsim.runtime.errors import require_extra


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``graphsim export``."""
    parser.add_argument("run", help="training run folder (with checkpoint.pt) or a checkpoint file")
    parser.add_argument("-o", "--output", required=True, help="ONNX file to write")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset (>= 17; default 18)")


def run(args: argparse.Namespace) -> int:
    """Export and print a JSON summary (path, size, model id, threshold)."""
    require_extra("torch", "train")
    require_extra("onnxscript", "train")
    from graphsim.export.onnx_export import export_run

    path, metadata = export_run(args.run, args.output, args.opset)
    summary = {
        "onnx": str(path),
        "size_bytes": path.stat().st_size,
        "model_id": metadata.model_id,
        "threshold": metadata.threshold,
        "training_data_hash": metadata.training_data_hash,
    }
    print(json.dumps(summary, indent=2))
    return 0
