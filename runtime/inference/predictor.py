"""The exported model on an onnxruntime CPU session: :class:`Predictor`, the shipped models'
paths (:data:`SHIPPED_MODELS`, :func:`resolve_model_path`), its :func:`session_options`, :func:`require_finite` and
:func:`all_finite`.

A model's metadata sets the preprocessing config; the per-vehicle history that feeds it lives in
:mod:`graphsim.runtime.inference.state`.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

import numpy as np
import onnxruntime as ort

from graphsim.runtime import PREPROCESS_VERSION
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES, OUTPUT_NAME, GraphInputs, ModelMetadata

# Models shipped as package data, by the name the CLIs' --model accepts. "default" is the compact
# architecture with ego-heading inputs in fp32, the best on layouts it never saw within the frame budget;
# "default-int8" the same run quantised (int8 st-gcn and LSTMs, calibrated on the validation split);
# "paper" the paper's architecture in the paper's map-axes frame (docs/results.md "Shipped models").
SHIPPED_MODELS: dict[str, str] = {
    "default": "graphsim_default.onnx",
    "default-int8": "graphsim_default_int8.onnx",
    "paper": "graphsim_paper.onnx",
}


def shipped_model_path(name: str = "default") -> Path:
    """Path of a shipped model inside the installed package.

    Raises:
        GraphsimInputError: ``name`` is not a key of :data:`SHIPPED_MODELS`.
    """
    if name not in SHIPPED_MODELS:
        raise GraphsimInputError(f"no shipped model named '{name}' (shipped: {', '.join(SHIPPED_MODELS)})")
    return Path(str(importlib.resources.files("graphsim.runtime").joinpath("models", SHIPPED_MODELS[name])))


def default_model_path() -> Path:
    """Path of the shipped default model inside the installed package."""
    return shipped_model_path("default")


def resolve_model_path(model: str | Path | None) -> Path:
    """The ``.onnx`` file a ``--model`` value names: ``None`` is the default model, a name in
    :data:`SHIPPED_MODELS` that is not also an existing file is that shipped model, anything else a path."""
    if model is None:
        return default_model_path()
    if isinstance(model, str) and model in SHIPPED_MODELS and not Path(model).exists():
        return shipped_model_path(model)
    return Path(model)


class Predictor:
    """One exported Graph-SIM (or baseline) ONNX model on an onnxruntime CPU session.

    Args:
        model_path: The ``.onnx`` file or a shipped model's name (:func:`resolve_model_path`);
            ``None`` loads the shipped default (``graphsim/runtime/models/graphsim_default.onnx``).
        intra_op_threads: onnxruntime intra-op threads (1: one core, the deployment target).

    Raises:
        GraphsimInputError: The file is missing or not a loadable model, lacks graphsim
            metadata, or was exported with another preprocessing version.
    """

    def __init__(self, model_path: str | Path | None = None, intra_op_threads: int = 1) -> None:
        path = resolve_model_path(model_path)
        if not path.is_file():
            what = "the shipped default model" if model_path is None else "model"
            raise GraphsimInputError(
                f"{what} file '{path}' does not exist (shipped model names: {', '.join(SHIPPED_MODELS)})"
            )
        if intra_op_threads < 1:
            raise GraphsimInputError(f"intra_op_threads must be >= 1, got {intra_op_threads}")
        try:
            session = ort.InferenceSession(
                str(path), sess_options=session_options(intra_op_threads), providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own untyped errors on bad files
            raise GraphsimInputError(f"{path}: not a loadable ONNX model: {exc}") from exc
        metadata = ModelMetadata.from_props(dict(session.get_modelmeta().custom_metadata_map), source=str(path))
        if metadata.preprocess_version != PREPROCESS_VERSION:
            raise GraphsimInputError(
                f"{path}: model was exported with preprocess_version {metadata.preprocess_version}, "
                f"this graphsim runtime implements preprocess_version {PREPROCESS_VERSION}; re-export the model"
            )
        names = {i.name for i in session.get_inputs()}
        missing = [n for n in INPUT_NAMES if n not in names]
        if missing or OUTPUT_NAME not in {o.name for o in session.get_outputs()}:
            raise GraphsimInputError(f"{path}: model lacks graphsim inputs {missing} or output '{OUTPUT_NAME}'")
        self.model_path = path
        self.metadata = metadata
        self._session = session
        self._outputs = [OUTPUT_NAME]

    @property
    def model_id(self) -> str:
        """The model's id, copied into every ``CrossingPredictions``."""
        return self.metadata.model_id

    @property
    def threshold(self) -> float:
        """``crossing = probability >= threshold``."""
        return self.metadata.threshold

    def predict(self, inputs: GraphInputs) -> np.ndarray:
        """Crossing probabilities of all targets in one session run.

        Args:
            inputs: The preprocessed targets of one frame (P >= 0).

        Returns:
            (P,) float32 probabilities in [0, 1], in ``inputs.target_track_ids`` order.

        Raises:
            GraphsimInputError: An input holds NaN or inf (a model fed inf answers with confidence).
        """
        require_finite(inputs)
        return self.predict_finite(inputs)

    def predict_finite(self, inputs: GraphInputs) -> np.ndarray:
        """:meth:`predict` for inputs that already passed :func:`require_finite` (as every
        ``VehicleState.prepare`` output has): the same run without a second pass over the arrays
        (1.6 MB at (20 targets, 100 objects), ≈ 5 % of the compact model's run).

        Returns:
            (P,) float32 probabilities in [0, 1], in ``inputs.target_track_ids`` order.
        """
        if inputs.num_targets == 0:
            return np.zeros(0, dtype=np.float32)
        (probability,) = self._session.run(self._outputs, inputs.feeds())
        return np.asarray(probability, dtype=np.float32).reshape(inputs.num_targets)


def session_options(intra_op_threads: int = 1) -> ort.SessionOptions:
    """The onnxruntime options of every :class:`Predictor` session.

    Measured on the reference CPU against each alternative (docs/benchmarks.md "Where an inference
    goes", ``python -m graphsim.tools.bench.session_bench``): ``ORT_ENABLE_EXTENDED`` (no NCHWc
    layouts) costs 5-9 % more; memory pattern or CPU arena off, no spinning and denormals as zero
    are within 1 % either way, so onnxruntime's defaults stay.
    """
    options = ort.SessionOptions()
    options.intra_op_num_threads = intra_op_threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


def require_finite(inputs: GraphInputs) -> None:
    """Refuse model inputs holding NaN or inf, naming the input and the first such target.

    Raises:
        GraphsimInputError: Naming the input array and the target's track id.
    """
    for name, arr in inputs.feeds().items():
        if not all_finite(arr):
            row = int(np.flatnonzero(~np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1))[0])
            raise GraphsimInputError(
                f"model input '{name}' of target '{inputs.target_track_ids[row]}' is not finite (refused)"
            )


def all_finite(arr: np.ndarray) -> bool:
    """``np.isfinite(arr).all()`` of a float array, in one read of it where possible.

    A NaN or inf makes the sum of squares NaN or inf, so a finite sum proves every element
    finite; only a non-finite sum (a non-finite element, or finite values past ~1e19 whose
    squares overflow) takes the elementwise test. The dot product reads the array once and writes
    nothing, about twice as fast as the elementwise test's bool array on (20, 100) frame inputs.
    """
    flat = arr.reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is an answer here, not an error
        square_sum = flat @ flat
    return bool(np.isfinite(square_sum)) or bool(np.isfinite(arr).all())
