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


def test_bench_preprocess_on_recorded_logs_times_each_on_its_own_map(capsys, tmp_path):
    """--log: windows of real logs on their own maps (not the synthetic grid), one case per log, with the
    map's size; a log without a target pedestrian, or --log on the runtime bench, is refused by name."""
    import numpy as np

    from graphsim.tools.bench.scenes import GridSpec, grid_lane_map, synthetic_scene, write_scene_log

    specs = {"big": GridSpec(intersections=4), "small": GridSpec(intersections=2)}
    big, small = (grid_lane_map(spec) for spec in specs.values())
    logs = [
        write_scene_log(tmp_path / f"{name}.mcap", grid_lane_map(spec), synthetic_scene(3, 12, 20, seed=1, spec=spec))
        for name, spec in specs.items()
    ]
    args = ["bench", "preprocess", "--json", "--windows", "4", "--no-progress", "--plot", str(tmp_path / "p.png")]
    assert main([*args, "--log", str(logs[0]), "--log", str(logs[1])]) == 0
    result = json.loads(capsys.readouterr().out)
    assert_names_the_machine(result)
    assert [c["log"] for c in result["cases"]] == [str(p) for p in logs]
    assert [c["lanes"] for c in result["cases"]] == [len(big.lanes), len(small.lanes)]
    assert len(big.lanes) > len(small.lanes)
    for case in result["cases"]:
        assert case["windows"] == 4 and case["targets"] == 3 and case["objects"] >= 12
        assert 0 < case["preprocess_ms"]["median"] <= case["preprocess_ms"]["p99"] and case["build_s"] > 0
        assert np.isclose(case["cpu_ms_per_target"], case["preprocess_cpu_ms"]["median"] / 3)
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cars = synthetic_scene(0, 12, 20, seed=5, spec=specs["small"])
    empty = write_scene_log(tmp_path / "cars.mcap", small, cars)
    capsys.readouterr()
    assert main([*args, "--log", str(empty)]) == 2
    assert f"{empty}: no 5-frame window with a target pedestrian (20 frames)" in capsys.readouterr().err
    assert main(["bench", "runtime", "--log", str(logs[0]), "--no-progress"]) == 2
    assert "--log applies to 'graphsim bench preprocess' only" in capsys.readouterr().err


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
