"""graphsim-stream with worker processes (``workers`` > 1) over real zenoh on loopback: the same
answers as one process, in order, status summed over the workers, workers that die with the
parent, and a killed worker restarted."""

import multiprocessing
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from graphsim.runtime.apps.stream import StreamServer
from graphsim.runtime.apps.stream_config import AnswerPolicy, StreamConfig
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.io.zenoh_keys import declare_publisher, wait_for_subscriber
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene
from tests.runtime.apps.test_stream import stream_executable
from tests.runtime.zenoh_helpers import Collector, free_tcp_port, loopback_settings, stream, wait_until

pytestmark = pytest.mark.timeout(180)

EVERY = {"answer_policy": AnswerPolicy.EVERY, "max_waiting_frames": 256, "max_answer_age_ms": 60_000.0}
VEHICLES = ("car0", "car1", "car2", "car3")  # a CRC-32 of the id would put all four on one worker


@pytest.fixture(scope="module")
def predictor(graphsim_model_path):
    return Predictor(graphsim_model_path)


def publisher(session, key):
    pub = declare_publisher(session, key)
    assert wait_for_subscriber(pub, 10.0), f"no subscriber matched {key}"
    return pub


def _run_fleet(predictor, workers: int, frames: int) -> tuple[dict, dict, dict]:
    """Every vehicle's raw answers, the process status and the per-vehicle statuses."""
    scenes = {v: [m.SerializeToString() for m in synthetic_scene(3, 8, frames, seed=i)] for i, v in enumerate(VEHICLES)}
    port = free_tcp_port()
    with stream(predictor, port, default_map=grid_lane_map(), workers=workers, **EVERY) as (server, collector):
        pubs = {v: publisher(collector.session, f"graphsim/{v}/tracks") for v in VEHICLES}
        for k in range(frames):
            for v, pub in pubs.items():
                pub.put(scenes[v][k])
            time.sleep(0.02)
        for v in VEHICLES:
            collector.wait_for(v, frames, timeout_s=60.0)
        # An answer is counted just after it is published: it can arrive here before the count.
        wait_until(lambda: server.status()["predictions_published"] == len(VEHICLES) * frames)
        total = server.status()
        per_vehicle = {v: server.vehicle_status(v) for v in VEHICLES}
        if workers == 1:  # the rounds ran on a thread of this process: no other process
            assert server.worker_pids() == [] and multiprocessing.active_children() == []
            assert total["vehicles_per_worker"] == [len(VEHICLES)]
        else:
            assert len(set(server.worker_pids())) == workers
            assert total["vehicles_per_worker"] == [2, 2]  # balanced as they arrived
            assert sorted(server.worker_of(v) for v in VEHICLES) == [0, 0, 1, 1]
        with collector.lock:
            raw = {v: list(collector.raw[v]) for v in VEHICLES}
    return raw, total, per_vehicle


def test_two_workers_answer_byte_identically_to_one_in_order_and_sum_their_status(predictor):
    frames = 30
    one, _, _ = _run_fleet(predictor, 1, frames)
    two, total, per_vehicle = _run_fleet(predictor, 2, frames)
    expected_ts = [m.timestamp_ns for m in synthetic_scene(0, 0, frames)]
    for v in VEHICLES:
        assert len(two[v]) == frames
        assert two[v] == one[v], v  # same bytes: probabilities, order, stamps
        answers = [pb.CrossingPredictions.FromString(b) for b in two[v]]
        assert [a.timestamp_ns for a in answers] == expected_ts
        assert sum(len(a.pedestrians) for a in answers) == 3 * (frames - 4)  # real predictions
    assert total["workers"] == 2 and total["workers_unavailable"] == 0 and total["worker_restarts"] == 0
    assert total["vehicle_ids"] == sorted(VEHICLES) and total["vehicles"] == len(VEHICLES)
    assert total["frames_received"] == total["predictions_published"] == len(VEHICLES) * frames
    assert total["dropped"] == {} and total["latency_ms"]["samples"] == len(VEHICLES) * frames
    assert total["tracks"] == sum(s["tracks"] for s in per_vehicle.values()) > 0
    for v, s in per_vehicle.items():
        assert s["vehicle"] == v and s["frames_received"] == s["predictions_published"] == frames


def test_status_queryables_and_parent_side_drops_reach_the_vehicles_worker(predictor):
    port = free_tcp_port()
    with stream(predictor, port, default_map=grid_lane_map(), workers=2, max_payload_bytes=64 << 10, **EVERY) as (
        server,
        collector,
    ):
        client = collector.session
        for v in VEHICLES:
            pub = publisher(client, f"graphsim/{v}/tracks")
            for m in synthetic_scene(1, 2, 3):
                pub.put(m.SerializeToString())
        for v in VEHICLES:
            collector.wait_for(v, 3)
        # Too large: dropped in the parent, counted in the vehicle's status by its worker.
        client.put("graphsim/car1/tracks", b"\0" * (100 << 10))
        assert wait_until(lambda: server.vehicle_status("car1")["dropped"].get("payload_too_large") == 1)
        replies = [r.ok for r in client.get("graphsim/*/status", timeout=5.0)]
        assert sorted(str(r.key_expr) for r in replies) == [f"graphsim/{v}/status" for v in sorted(VEHICLES)]
        err = list(client.get("graphsim/nobody/status", timeout=5.0))
        assert len(err) == 1 and err[0].err is not None
        total = server.status()
    assert total["frames_received"] == 3 * len(VEHICLES) + 1
    assert total["dropped"] == {"payload_too_large": 1}
    assert total["queue_size"] == 2 * StreamConfig().queue_size


def test_a_killed_worker_is_reported_and_restarted_and_its_vehicle_answered_again(predictor):
    port = free_tcp_port()
    scene = [m.SerializeToString() for m in synthetic_scene(2, 4, 12)]
    with stream(predictor, port, default_map=grid_lane_map(), workers=2, **EVERY) as (server, collector):
        pub = publisher(collector.session, "graphsim/car0/tracks")
        for data in scene[:6]:
            pub.put(data)
        collector.wait_for("car0", 6)
        index = server.worker_of("car0")
        old_pid = server.worker_pids()[index]
        other_pid = server.worker_pids()[1 - index]
        os.kill(old_pid, signal.SIGKILL)
        assert wait_until(lambda: server.status()["worker_restarts"] == 1, timeout_s=60.0)
        assert wait_until(lambda: server.worker_pids()[index] not in (None, old_pid), timeout_s=60.0)
        assert server.worker_pids()[1 - index] == other_pid  # the other worker was left alone
        total = server.status()
        assert f"(pid {old_pid}) exited with code -9; restarted" in total["last_error"]
        assert total["dropped"].get("internal_error", 0) >= 1
        for data in scene[6:]:
            pub.put(data)
        answers = collector.wait_for("car0", 12, timeout_s=60.0)
    # The restarted worker answers the vehicle again, its history started over.
    assert [a.timestamp_ns for a in answers] == [m.timestamp_ns for m in synthetic_scene(2, 4, 12)]
    assert all(len(a.pedestrians) == 0 for a in answers[6:10]) and len(answers[11].pedestrians) == 2


def _in_flight(server, index: int) -> int:
    """Messages the parent wrote to worker ``index`` that it has not yet settled (counted)."""
    return sum(server._pool._router.slots[index].in_flight.values())


def test_a_killed_workers_queued_frames_and_the_parents_drops_while_it_restarts_count_in_the_vehicle(predictor):
    port = free_tcp_port()
    scene = [m.SerializeToString() for m in synthetic_scene(2, 4, 22)]
    queue_size = 8
    with stream(predictor, port, default_map=grid_lane_map(), workers=2, **{**EVERY, "queue_size": queue_size}) as (
        server,
        collector,
    ):
        pub = publisher(collector.session, "graphsim/car0/tracks")
        for data in scene[:3]:
            pub.put(data)
        collector.wait_for("car0", 3)
        index = server.worker_of("car0")
        assert wait_until(lambda: _in_flight(server, index) == 0)  # the three are settled
        old_pid = server.worker_pids()[index]
        os.kill(old_pid, signal.SIGSTOP)  # it reads nothing more: the next five wait in its pipe
        for data in scene[3:8]:
            pub.put(data)
        assert wait_until(lambda: _in_flight(server, index) == 5)
        os.kill(old_pid, signal.SIGKILL)
        assert wait_until(lambda: server.worker_pids()[index] not in (None, old_pid), timeout_s=60.0)
        new_pid = server.worker_pids()[index]
        os.kill(new_pid, signal.SIGSTOP)  # still loading its model: it cannot be ready while stopped
        try:
            for data in scene[8:19]:  # queue_size of them wait in the parent, the other three are dropped
                pub.put(data)
            assert wait_until(lambda: server.status()["dropped"].get("queue_full") == 3)
        finally:
            os.kill(new_pid, signal.SIGCONT)
        answers = collector.wait_for("car0", 3 + queue_size, timeout_s=60.0)
        assert wait_until(lambda: server.vehicle_status("car0")["predictions_published"] == queue_size)
        vehicle = server.vehicle_status("car0")
        total = server.status()
    # The restarted worker answered what waited for it; the vehicle's status counts the rest.
    assert [a.timestamp_ns for a in answers[3:]] == [m.timestamp_ns for m in synthetic_scene(2, 4, 22)[8:16]]
    assert vehicle["dropped"] == {"internal_error": 5, "queue_full": 3}
    assert vehicle["frames_received"] == 5 + 3 + queue_size
    assert total["dropped"]["internal_error"] == 1 + 5  # the crash itself, and what it held
    assert total["dropped"]["queue_full"] == 3 and total["worker_restarts"] == 1


def test_workers_are_validated_and_refused_with_an_adapter(predictor):
    with pytest.raises(GraphsimInputError, match="workers"):
        StreamConfig(workers=0)
    with pytest.raises(GraphsimInputError, match="--ros2"):
        StreamServer(StreamConfig(workers=2), predictor, adapter=object())


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited (a container's init may not reap it at once)


def _stream_process(tmp_path, port, *flags):
    map_path = tmp_path / "map.pb"
    map_path.write_bytes(grid_lane_map().SerializeToString())
    cmd = [
        *stream_executable(),
        *("--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--no-gossip"),
        *("--map", str(map_path), *flags),
    ]
    log_path = tmp_path / "stream.log"
    with open(log_path, "wb") as log_file:
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log_file), log_path


@pytest.mark.parametrize("how", ["sigkill", "sigterm", "sigint"])
def test_workers_end_with_the_parent(tmp_path, graphsim_model_path, how):
    port = free_tcp_port()
    proc, log_path = _stream_process(tmp_path, port, "--model", str(graphsim_model_path), "--workers", "2")
    collector = None
    try:
        collector = Collector(port, connect_timeout_s=90.0)
        pub = publisher(collector.session, "graphsim/w/tracks")
        pub.put(synthetic_scene(1, 2, 1)[0].SerializeToString())
        assert len(collector.wait_for("w", 1)) == 1
        workers = [p for p in _children(proc.pid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text()]
        assert len(workers) == 2, log_path.read_text()
        if how == "sigkill":
            proc.kill()
        else:
            proc.send_signal(signal.SIGTERM if how == "sigterm" else signal.SIGINT)
        proc.wait(timeout=30)
        if how != "sigkill":
            assert proc.returncode == 0 and "stopped cleanly" in log_path.read_text(), log_path.read_text()
        assert wait_until(lambda: not any(_alive(p) for p in workers), timeout_s=20.0), log_path.read_text()
    finally:
        if collector is not None:
            collector.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_worker_that_cannot_start_fails_the_start_with_its_error(tmp_path, graphsim_model_path):
    model = tmp_path / "model.onnx"
    model.write_bytes(Path(graphsim_model_path).read_bytes())
    parent_predictor = Predictor(model)
    model.write_bytes(b"not an onnx model")  # the workers load the file after the parent did
    config = StreamConfig(zenoh=loopback_settings(free_tcp_port(), listen=True), workers=2)
    server = StreamServer(config, parent_predictor, grid_lane_map())
    with pytest.raises(GraphsimInputError, match=r"worker \d did not start: .*not a loadable ONNX model"):
        server.start()
    assert wait_until(lambda: multiprocessing.active_children() == [], timeout_s=10.0)


def test_a_churn_of_one_frame_ids_is_spread_and_forgotten_ids_leave_nothing_routed(predictor):
    port = free_tcp_port()
    frame = synthetic_scene(1, 2, 1, seed=3)[0].SerializeToString()
    scene = [m.SerializeToString() for m in synthetic_scene(1, 2, 40)]
    overrides = {"new_vehicle_idle_s": 0.5, "max_new_vehicles": 4}
    with stream(predictor, port, default_map=grid_lane_map(), workers=2, **overrides) as (server, collector):
        pub = publisher(collector.session, "graphsim/steady/tracks")
        for k in range(40):
            pub.put(scene[k])
            for j in range(5):
                collector.session.put(f"graphsim/churn{5 * k + j}/tracks", frame)
            time.sleep(0.02)
        router = server._pool._router
        # The one-frame ids are forgotten (replaced or idle): only the steady vehicle is still routed.
        assert wait_until(lambda: server.status()["vehicles"] == 1, timeout_s=30.0)
        assert wait_until(lambda: sum(router.assignment.active_vehicles()) == 1)
        total = server.status()
        index = server.worker_of("steady")
        assert router.assignment.active_vehicles()[index] == 1
        assert total["vehicles_per_worker"][index] == 1 and total["vehicles_per_worker"][1 - index] == 0
        assert {server.worker_of(f"churn{i}") for i in range(200)} == {0, 1}  # spread over both
    # Every churn id was held and forgotten, or refused before it was held (one frame each: never shed).
    refused = total["dropped"].get("queue_full", 0)
    assert total["evicted_new_vehicles"] + total["evicted_vehicles"] == 200 - refused


def test_a_bursting_vehicles_frames_beyond_its_credit_are_shed_in_the_parent_and_counted_for_it(predictor):
    port = free_tcp_port()
    burst = [m.SerializeToString() for m in synthetic_scene(10, 40, 300, seed=2)]
    with stream(predictor, port, default_map=grid_lane_map(), workers=2) as (server, collector):
        pub = publisher(collector.session, "graphsim/burst/tracks")
        for data in burst:
            pub.put(data)
        keys = ("predictions_published", "stale", "expired", "dropped_total")

        def settled() -> bool:
            st = server.vehicle_status("burst")
            return st is not None and sum(st[k] for k in keys) == len(burst) and server.status()["queue_depth"] == 0

        assert wait_until(settled, timeout_s=60.0)
        vehicle, total = server.vehicle_status("burst"), server.status()
        parent_shed = server._pool._router.totals.dropped.get(DropReason.SHED, 0)
        assert wait_until(lambda: collector.count("burst") == vehicle["predictions_published"] >= 1)
    # At most max_waiting_frames of its frames were on the way to its worker at once: every frame
    # shed was shed in the parent (never pickled nor read by the worker), and counted for the vehicle.
    assert parent_shed > 0 and vehicle["dropped"] == {"shed": parent_shed} == total["dropped"], vehicle
    assert vehicle["frames_received"] == total["frames_received"] == len(burst)
