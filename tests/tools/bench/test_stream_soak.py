"""The stream soak script: short churn and independent-arrival fleet scenarios against a real
graphsim-stream subprocess, the arrival phases and the paced publisher."""

import threading

import pytest

from graphsim.tools.bench.stream_harness import Arrivals, arrival_phases_s, send_frames
from graphsim.tools.bench.stream_soak import fleet_phases_s, goals, group_label, main, run_scenario

_SMALL = {"rate_hz": 10.0, "pedestrians": 2, "objects": 6, "burst_frames": 0, "model": None}  # seconds-long scenarios


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_short_churn_scenario_answers_every_calm_frame_and_writes_nothing():
    result = run_scenario("churn", vehicles=3, duration_s=1.5, churn_hz=100.0, **_SMALL)
    assert result["calm_vehicles"] == 2 and result["frames_sent"] == 30
    assert result["frames_answered"] + result["frames_skipped"] == 30 and result["frames_lost"] == 0
    assert result["evicted_new_vehicles"] > 0  # the churn reached the stream
    assert 0 < result["split_ms"]["frames"] <= 2 * (15 - 5)  # the calm answers after the first window
    assert result["split_ms"]["compute"]["median"] > 0
    assert result["stream_cpu_ms_per_frame"]["parent"] > 0 and result["stream_cpu_ms_per_frame"]["children"] == 0
    assert result["files_written_under_home"] == [] and result["stream_exit_code"] == 0
    checked = goals({"churn": result})
    assert checked["churn_no_frame_lost"] and checked["churn_nothing_written_under_home"]


def test_independent_phases_are_seeded_distinct_and_within_the_period_aligned_ones_zero():
    names = [f"v{i}" for i in range(8)]
    assert arrival_phases_s(names, Arrivals.ALIGNED, 10.0) == dict.fromkeys(names, 0.0)
    phases = arrival_phases_s(names, Arrivals.INDEPENDENT, 10.0, seed=3)
    assert phases == arrival_phases_s(names, Arrivals.INDEPENDENT, 10.0, seed=3)
    assert phases != arrival_phases_s(names, Arrivals.INDEPENDENT, 10.0, seed=4)
    assert len(set(phases.values())) == 8 and all(0.0 <= p < 0.1 for p in phases.values())


class _Recorder:
    """A publisher that records the order of its puts."""

    def __init__(self, log: list, name: str) -> None:
        self._log, self._name = log, name

    def put(self, data: bytes) -> None:
        self._log.append((self._name, data))


def test_send_frames_puts_each_vehicles_frames_in_its_phase_order():
    log: list = []
    names = ["a", "b", "c"]
    pubs = {v: [_Recorder(log, v)] for v in names}
    scenes = {v: [(f"{v}{k}".encode(),) for k in range(3)] for v in names}
    phases = {"a": 0.004, "b": 0.0, "c": 0.002}
    sent: dict = {}
    late = send_frames(pubs, scenes, [10, 20, 30], 3, 100.0, sent, threading.Lock(), phases)
    assert [d.decode() for _, d in log] == ["b0", "c0", "a0", "b1", "c1", "a1", "b2", "c2", "a2"]
    assert len(late) == 9 and len(sent) == 9  # one wake-up per vehicle's frame
    log.clear()
    late = send_frames(pubs, scenes, [10, 20, 30], 3, 100.0, {}, threading.Lock())
    assert [d.decode() for _, d in log] == ["a0", "b0", "c0", "a1", "b1", "c1", "a2", "b2", "c2"]
    assert len(late) == 3  # aligned: one wake-up per period


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_short_independent_fleet_records_its_phases_and_counts_every_frame():
    result = run_scenario(
        "fleet",
        vehicles=3,
        duration_s=2.0,
        churn_hz=1.0,
        stream_flags=("--workers", "2"),
        arrivals=Arrivals.INDEPENDENT,
        arrival_seed=5,
        **_SMALL,
    )
    phases = result["arrival_phases_ms"]
    assert result["arrivals"] == "independent" and sorted(phases) == ["v0", "v1", "v2"]
    expected = fleet_phases_s(3, Arrivals.INDEPENDENT, 10.0, 5)
    assert phases == {v: 1e3 * t for v, t in expected.items()}
    assert len(set(phases.values())) == 3 and all(0.0 <= p < 100.0 for p in phases.values())
    assert result["frames_sent"] == 60 and result["frames_lost"] == 0
    assert result["frames_answered"] + result["frames_skipped"] == 60 and result["frames_answered"] > 0
    assert sorted(result["vehicles_per_worker"]) == [1, 2]  # three vehicles over two workers
    assert result["stream_cpu_ms_per_frame"]["children"] > 0  # the workers computed
    assert result["stream_exit_code"] == 0


def test_group_labels_name_the_arrival_mode_and_worker_count_where_several_run():
    both = [Arrivals.ALIGNED, Arrivals.INDEPENDENT]
    assert group_label(Arrivals.INDEPENDENT, 2, both, [1, 2]) == "independent_w2"
    assert group_label(Arrivals.ALIGNED, 2, [Arrivals.ALIGNED], [1, 2]) == "w2"
    assert group_label(Arrivals.ALIGNED, 1, [Arrivals.ALIGNED], [1]) == ""


@pytest.mark.parametrize("arrivals", ["sideways", "aligned,aligned", ""])
def test_bad_arrivals_are_refused(arrivals, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--arrivals", arrivals, "--duration-s", "0.1"])
    assert exc.value.code == 2 and "--arrivals" in capsys.readouterr().err
