from collections import Counter

import pytest

from graphsim.runtime.apps.cli import main
from graphsim.runtime.io.foxglove_scene import TOPIC_SCENE, TOPIC_SCENE_MAP
from graphsim.runtime.io.mcap_log import TOPIC_CROSSING, TOPIC_TRACKS, iter_log
from graphsim.tools.demo.demo import ANNOTATED_NAME, bundled_demo_log, run_demo


def count(path, topic):
    return sum(1 for _ in iter_log(path, topics=[topic]))


def test_demo_falls_back_to_the_bundled_log(tmp_path, graphsim_model_path, capsys, monkeypatch):
    from graphsim.tools.demo import demo

    monkeypatch.setattr(demo, "sim_unavailable_reason", lambda: "libsumo does not load (test)")
    code = main(["demo", "--out", str(tmp_path), "--model", str(graphsim_model_path), "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "using the bundled log: libsumo does not load (test)" in out
    assert f"scene: bundled log {bundled_demo_log()}" in out
    output = tmp_path / ANNOTATED_NAME
    assert str(output.resolve()) in out and "Foxglove" in out
    frames = count(bundled_demo_log(), TOPIC_TRACKS)
    assert frames >= 100
    assert f"frames: {frames} " in out
    assert count(output, TOPIC_CROSSING) == frames
    predictions = [m.message for m in iter_log(output, topics=[TOPIC_CROSSING])]
    assert sum(len(p.pedestrians) for p in predictions) > 0
    # The scene channel is decodable foxglove data (iter_log skips foxglove schemas).
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(output, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        scenes = Counter(
            (channel.topic, decoded.DESCRIPTOR.full_name, decoded.entities[0].id)
            for _, channel, _, decoded in reader.iter_decoded_messages(topics=[TOPIC_SCENE, TOPIC_SCENE_MAP])
        )
    # Decoded from the log's own schema, as Foxglove reads it: the map once, the pedestrians per frame.
    assert scenes == {
        (TOPIC_SCENE, "foxglove.SceneUpdate", "graphsim-pedestrians"): frames,
        (TOPIC_SCENE_MAP, "foxglove.SceneUpdate", "graphsim-map"): 1,
    }


def test_demo_simulates_when_sumo_is_installed(tmp_path, graphsim_model_path):
    pytest.importorskip("libsumo")
    result = run_demo(tmp_path, model_path=str(graphsim_model_path), use_sim=True, duration_s=3.0, show_progress=False)
    assert result.source == "simulated"
    assert result.input_log.is_relative_to(tmp_path)
    frames = count(result.input_log, TOPIC_TRACKS)
    assert frames > 0 and result.summary.frames == frames
    assert count(result.output_log, TOPIC_CROSSING) == frames


def test_demo_refuses_to_simulate_without_sumo(tmp_path, graphsim_model_path, monkeypatch, capsys):
    from graphsim.tools.demo import demo

    monkeypatch.setattr(demo, "sim_unavailable_reason", lambda: "the 'sim' extra is not installed")
    assert main(["demo", "--sim", "--out", str(tmp_path), "--model", str(graphsim_model_path)]) == 3
    assert "cannot simulate the demo: the 'sim' extra is not installed" in capsys.readouterr().err


def test_demo_without_a_model_says_which_file_is_missing(tmp_path, monkeypatch, capsys):
    from graphsim.runtime.inference import predictor

    monkeypatch.setattr(predictor, "default_model_path", lambda: tmp_path / "models" / "graphsim_default.onnx")
    assert main(["demo", "--bundled", "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "graphsim_default.onnx" in capsys.readouterr().err
