"""The zenoh end-to-end latency bench and the annotate throughput bench, on tiny inputs."""

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.bench.plots import plot_latency
from graphsim.tools.bench.runtime_bench import bench_annotate_throughput
from graphsim.tools.bench.stream_harness import Arrivals, arrival_phases_s
from graphsim.tools.bench.zenoh_bench import bench_zenoh_latency
from tests.runtime.zenoh_helpers import write_log


@pytest.mark.timeout(120)
def test_zenoh_latency_bench_answers_every_frame_and_plots(tmp_path, graphsim_model_path):
    result = bench_zenoh_latency(
        graphsim_model_path, duration_s=1.0, vehicles=2, pedestrians=2, objects=6, return_samples=True
    )
    assert result["frames_sent"] == 20 and result["frames_answered"] == 20
    assert result["frames_timed"] == 2 * (10 - 5)  # the first window (5 frames) is not timed
    assert result["stream_exit_code"] == 0
    assert result["server_dropped"] == {}
    assert result["arrivals"] == "aligned" and result["arrival_phases_ms"] == {"v0": 0.0, "v1": 0.0}
    assert 0 < result["latency_ms"]["median"] <= result["latency_ms"]["p99"] <= result["latency_ms"]["max"]
    assert result["server_latency_ms"]["samples"] == 20
    split = result["split_ms"]
    assert split["frames"] == result["frames_timed"]
    for part in ("to_stream", "queue", "compute", "compute_cpu", "publish", "from_stream", "transport", "overhead"):
        assert 0 <= split[part]["median"] <= split[part]["p99"] <= split[part]["max"], part
    assert split["compute"]["max"] < result["latency_ms"]["max"]  # a frame's compute is part of its latency
    cpu = result["stream_cpu_ms_per_frame"]  # one process: the compute is the parent's, no child
    assert cpu["parent"] > 0 and cpu["children"] == 0
    assert 0 <= result["send_late_ms"]["median"] <= result["send_late_ms"]["p99"] <= result["send_late_ms"]["max"]
    png = plot_latency(np.asarray(result["samples_ms"]), result, tmp_path / "plots" / "zenoh.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.timeout(120)
def test_zenoh_latency_bench_with_independent_arrivals_answers_every_frame_and_records_the_phases(graphsim_model_path):
    result = bench_zenoh_latency(
        graphsim_model_path,
        duration_s=1.0,
        vehicles=3,
        pedestrians=2,
        objects=6,
        arrivals=Arrivals.INDEPENDENT,
        arrival_seed=7,
    )
    assert result["frames_sent"] == result["frames_answered"] == 30 and result["stream_exit_code"] == 0
    expected = arrival_phases_s(["v0", "v1", "v2"], Arrivals.INDEPENDENT, 10.0, seed=7)
    assert result["arrivals"] == "independent" and result["arrival_seed"] == 7
    assert result["arrival_phases_ms"] == {v: 1e3 * t for v, t in expected.items()}
    assert len(set(result["arrival_phases_ms"].values())) == 3


@pytest.mark.timeout(120)
def test_zenoh_latency_bench_ros2_mode_publishes_cdr_to_the_ros2_stream(graphsim_model_path):
    result = bench_zenoh_latency(graphsim_model_path, duration_s=1.0, pedestrians=2, objects=6, ros2=True)
    assert result["wire"] == "ros2" and "--ros2" in result["command"].split()
    assert result["frames_sent"] == result["frames_answered"] == 10 and result["frames_timed"] == 10 - 5
    assert result["stream_exit_code"] == 0 and result["server_dropped"] == {}
    assert result["server_latency_ms"]["samples"] == 10
    assert result["server_stage_ms"]["inference"]["samples"] == 10
    assert 0 < result["latency_ms"]["median"] <= result["latency_ms"]["p99"] <= result["latency_ms"]["max"]
    assert result["split_ms"]["frames"] == 0  # the answers carry rmw_zenoh's attachment, not graphsim's timing
    with pytest.raises(GraphsimInputError, match="one vehicle"):
        bench_zenoh_latency(graphsim_model_path, vehicles=2, ros2=True)


def test_annotate_throughput_bench(tmp_path, graphsim_model_path):
    log = write_log(tmp_path / "scene.mcap", frames=12)
    result = bench_annotate_throughput(str(graphsim_model_path), log)
    assert result["log"] == "scene.mcap" and result["frames"] == 12
    assert result["predictions"] == 4 * (12 - 4)
    assert result["frames_per_s"] == pytest.approx(12 / result["wall_s"])
