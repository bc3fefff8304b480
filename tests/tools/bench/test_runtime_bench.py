import pytest

from graphsim.runtime.inference.predictor import Predictor
from graphsim.tools.bench.runtime_bench import TorchEager, bench_case


@pytest.fixture(scope="module")
def predictor(graphsim_model_path):
    return Predictor(graphsim_model_path)


def test_bench_case_splits_preprocess_into_window_and_prepare(predictor):
    result = bench_case(predictor, 2, 10, 50, None, show_progress=False)
    assert result["frames"] == 50 and result["torch"] is None
    # Per frame window + prepare = preprocess, both >= 0: neither median can exceed preprocess's.
    for part in ("window_ms", "prepare_ms"):
        assert 0 < result[part]["median"] <= result["preprocess_ms"]["median"]
        assert result[part]["median"] <= result[part]["p99"]


def test_torch_runs_in_a_second_pass_over_the_same_frames(predictor):
    result = bench_case(predictor, 2, 10, 3, TorchEager(predictor), show_progress=False)
    torch = result["torch"]
    assert result["frames"] == 3
    assert torch["inference_ms"]["median"] > 0 and torch["onnx_inference_cpu_ms"]["median"] > 0
    # torch total = the runtime's frame minus its inference (>= 0) plus torch's, frame by frame.
    assert torch["total_ms"]["median"] >= torch["inference_ms"]["median"]
    assert torch["speedup_total"] > 0 and torch["speedup_total_cpu"] > 0
