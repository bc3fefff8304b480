"""``python -m graphsim.tools.bench.frame_compare``: several models timed on the same frames, interleaved."""

import json

import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.tools.bench.frame_compare import compare_frames, main


def test_every_model_is_timed_on_every_frame_and_the_first_is_the_reference():
    result = compare_frames(
        ["default", "default-int8", "default"], targets=3, objects=12, frames=4, show_progress=False
    )
    assert result["frames"] == 4 and result["machine"]["cpu_model"]
    first, int8, again = result["models"]
    assert first["ratio_to_first"] == {"median_of_frame_ratios": 1.0, "ratio_of_medians": 1.0}
    assert int8["model_id"] == Predictor("default").model_id + "-int8" == again["model_id"] + "-int8"
    for row in result["models"]:
        assert row["total_cpu_ms"]["median"] > 0 and row["inference_ms"]["median"] > 0
        assert row["total_cpu_ms"]["p99"] >= row["total_cpu_ms"]["median"]


def test_bad_arguments_are_refused(capsys):
    with pytest.raises(GraphsimInputError, match="at least one model"):
        compare_frames([])
    with pytest.raises(GraphsimInputError, match="frames must be >= 1"):
        compare_frames(["default"], frames=0)
    assert main(["--models", "default", "--case", "20by100"]) == 2
    assert "--case must be PxN" in capsys.readouterr().err
    assert main(["--models", "no-such-model.onnx", "--frames", "1"]) == 2
    assert "no-such-model.onnx" in capsys.readouterr().err


def test_the_cli_prints_json(capsys):
    assert main(["--models", "default", "--case", "2x8", "--frames", "2", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [m["model"] for m in out["models"]] == ["default"] and out["targets"] == 2 and out["objects"] == 8
