import json

import onnxruntime as ort

from graphsim.runtime.apps.cli import main
from graphsim.tools.bench.machine import machine_info


def assert_names_the_machine(result):
    """Every JSON report says which CPU, ISA and onnxruntime its numbers come from."""
    assert result["machine"] == json.loads(json.dumps(machine_info()))
    assert result["machine"]["onnxruntime"] == ort.__version__


def test_bench_preprocess_json(capsys, tmp_path):
    plot = tmp_path / "pre.png"
    code = main(
        [
            "bench",
            "preprocess",
            "--json",
            "--windows",
            "3",
            "--cases",
            "1x10,4x20",
            "--no-progress",
            "--plot",
            str(plot),
        ]
    )
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert [(c["targets"], c["objects"], c["windows"]) for c in result["cases"]] == [(1, 10, 3), (4, 20, 3)]
    assert_names_the_machine(result)
    for case in result["cases"]:
        assert 0 < case["preprocess_ms"]["median"] <= case["preprocess_ms"]["p99"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_preprocess_with_a_model_runs_its_preprocessing(capsys, monkeypatch):
    from graphsim.runtime.inference.predictor import Predictor
    from graphsim.runtime.preprocessing.config import PreprocessConfig
    from graphsim.tools.bench import preprocess_bench

    seen = []
    real = preprocess_bench.Preprocessor

    def recording(lane_map, config):
        seen.append(config)
        return real(lane_map, config)

    monkeypatch.setattr(preprocess_bench, "Preprocessor", recording)
    args = ["bench", "preprocess", "--json", "--windows", "2", "--cases", "1x10", "--no-progress"]
    assert main([*args, "--model", "default"]) == 0
    result = json.loads(capsys.readouterr().out)
    model = Predictor("default")
    assert model.metadata.preprocess != PreprocessConfig()  # else this test could not tell the two apart
    assert seen == [model.metadata.preprocess]
    assert result["config_source"] == str(model.model_path)
    assert main(args) == 0
    assert seen[1] == PreprocessConfig()
    assert json.loads(capsys.readouterr().out)["config_source"] == "PreprocessConfig()"


def test_bench_runtime_json_with_torch_ratio(capsys, tmp_path, graphsim_model_path):
    plot = tmp_path / "rt.png"
    code = main(
        [
            "bench",
            "runtime",
            "--json",
            "--windows",
            "3",
            "--cases",
            "2x10",
            "--model",
            str(graphsim_model_path),
            "--no-zenoh",
            "--no-annotate",
            "--no-progress",
            "--plot",
            str(plot),
        ]
    )
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    (case,) = result["cases"]
    assert case["targets"] == 2 and case["objects"] == 10 and case["frames"] == 3
    for stage in ("decode", "preprocess", "inference", "encode", "total"):
        assert case[f"{stage}_ms"]["median"] > 0
    assert case["torch"]["inference_ms"]["median"] > 0 and case["torch"]["speedup_total"] > 0
    assert "random weights" in result["torch_model"]
    assert result["zenoh"] is None and result["annotate"] is None
    assert_names_the_machine(result)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
