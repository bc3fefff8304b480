"""``graphsim export RUN -o model.onnx``: a training run to an ONNX model for the runtime."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from graphsim.export.quantize import Int8Form, Int8InputLayer, Precision
from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.inputs import ModelMetadata


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``graphsim export``."""
    parser.add_argument(
        "run",
        help="training run folder (with checkpoint.pt), a checkpoint file, or (--precision int8) an fp32 .onnx",
    )
    parser.add_argument("-o", "--output", required=True, help="ONNX file to write")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset (>= 17; default 18)")
    parser.add_argument(
        "--precision",
        choices=["fp32", "int8"],
        default="fp32",
        help="fp32 (the trained function, default) or int8 (quantised, a deviation: needs --calibration-data)",
    )
    parser.add_argument(
        "--calibration-data", type=Path, help="labelled .mcap logs; int8 calibrates on their val (else train) split"
    )
    parser.add_argument(
        "--int8-form",
        choices=[f.value for f in Int8Form],
        default=Int8Form.U8S8_7BIT.value,
        help="int8: integer types of the products (default u8s8-7bit: exact on every CPU; graphsim.export.quantize)",
    )
    parser.add_argument(
        "--int8-input-layer",
        choices=[f.value for f in Int8InputLayer],
        default=Int8InputLayer.FP32.value,
        help="int8: keep the first layer's products (which read the input features) fp32 (default) or quantise them",
    )
    parser.add_argument("--cache-dir", type=Path, default=None, help="prepared-window cache (default ~/.cache)")


def run(args: argparse.Namespace) -> int:
    """Export and print a JSON summary (path, size, model id, threshold)."""
    precision, form = Precision(args.precision), Int8Form(args.int8_form)
    input_layer = Int8InputLayer(args.int8_input_layer)
    from_onnx = Path(args.run).suffix == ".onnx"
    if from_onnx and precision is not Precision.INT8:
        raise GraphsimInputError(f"{args.run} is already an ONNX model: only --precision int8 quantises one")
    if not from_onnx:
        require_extra("torch", "train")
        require_extra("onnxscript", "train")
    extra = {}
    if precision is Precision.INT8:
        if args.calibration_data is None:
            raise GraphsimInputError("--precision int8 needs --calibration-data DIR (labelled .mcap logs)")
        from graphsim.train.data.windows import default_cache_dir

        cache = args.cache_dir or default_cache_dir()
        if from_onnx:
            from graphsim.export.quantize import quantize_onnx_int8

            path, metadata, max_diff = quantize_onnx_int8(
                args.run, args.output, args.calibration_data, cache, form, input_layer
            )
        else:
            from graphsim.export.onnx_export import export_run_int8

            path, metadata, max_diff = export_run_int8(
                args.run, args.output, args.calibration_data, args.opset, cache, form, input_layer
            )
        import onnx

        from graphsim.export.saturation import saturation_prone_weights

        prone = saturation_prone_weights(onnx.load(str(path)))
        extra = {
            "int8_form": form.value,
            "int8_input_layer": input_layer.value,
            "calibration_max_abs_diff_vs_fp32": max_diff,
            # > 0: wrong on x86 CPUs without VNNI (int16 pair sums saturate), see graphsim.export.saturation
            "saturation_prone_weights": len(prone),
        }
    else:
        from graphsim.export.onnx_export import export_run

        path, metadata = export_run(args.run, args.output, args.opset)
    import onnx

    props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    written = ModelMetadata.from_props(props, str(path))
    summary = {
        "onnx": str(path),
        "size_bytes": path.stat().st_size,
        "model_id": metadata.model_id,
        "threshold": metadata.threshold,
        "threshold_rule": metadata.threshold_rule,
        # folded into the graph: the threshold applies to the calibrated probability
        "calibration": written.calibration,
        "training_data_hash": metadata.training_data_hash,
        "precision": args.precision,
        **extra,
    }
    print(json.dumps(summary, indent=2))
    return 0
