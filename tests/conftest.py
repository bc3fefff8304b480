"""Fixtures shared across the test suite (keep them generic; add yours below)."""

import signal
from pathlib import Path

import pytest
from hypothesis import settings

from graphsim.runtime.inference.predictor import default_model_path

# Property tests draw the same examples on every machine and run (no example database carried
# between runs): a CI result never depends on which random examples a run happened to draw.
settings.register_profile("graphsim", derandomize=True, database=None, print_blob=True)
settings.load_profile("graphsim")

# A run started without job control (`cmd &` in a script, nohup) inherits SIGINT ignored, and so would
# every graphsim process the tests start: a Python child that starts with SIGINT ignored never raises
# KeyboardInterrupt, and the signal tests send real Ctrl-Cs. A handler in this process is reset to the
# default at exec, so the children get a deliverable SIGINT again.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _export_untrained_model(path: Path) -> Path:
    """A real Graph-SIM network, untrained (seeded), exported with graphsim.export."""
    import torch

    from graphsim.export.onnx_export import export_onnx
    from graphsim.runtime.common.configio import to_dict
    from graphsim.runtime.preprocessing.config import PreprocessConfig
    from graphsim.runtime.preprocessing.inputs import ModelMetadata
    from graphsim.train.models.config import ModelConfig
    from graphsim.train.models.registry import build_model

    torch.set_num_threads(1)
    pre = PreprocessConfig()
    cfg = ModelConfig()
    torch.manual_seed(0)
    model = build_model(cfg, pre)
    metadata = ModelMetadata(model_id="graphsim-untrained-test", preprocess=pre, model_config=to_dict(cfg))
    return export_onnx(model, metadata, path)


@pytest.fixture(scope="session")
def graphsim_model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An exported ONNX model: the shipped default when present, else an untrained export."""
    shipped = default_model_path()
    if shipped.is_file():
        return shipped
    return _export_untrained_model(tmp_path_factory.mktemp("model") / "untrained.onnx")
