"""graphsim-stream over real zenoh on loopback: answers, drops, caps, restarts, shutdown."""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.annotate_options import AnnotateOptions
from graphsim.runtime.apps.replay import ReplayConfig, replay
from graphsim.runtime.apps.stream import StreamServer
from graphsim.runtime.apps.stream_cli import add_arguments, stream_config_from_args
from graphsim.runtime.apps.stream_config import AnswerPolicy, StreamConfig
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.predictor import Predictor
from graphsim.runtime.inference.state import StateConfig, VehicleState
from graphsim.runtime.io.mcap_log import TOPIC_CROSSING, iter_log, load_map
from graphsim.runtime.io.zenoh_keys import ServerTiming, ZenohSettings, declare_publisher, wait_for_subscriber
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene
from tests.runtime.zenoh_helpers import (
    Collector,
    free_tcp_port,
    loopback_settings,
    status,
    stream,
    wait_until,
    write_log,
)

pytestmark = pytest.mark.timeout(120)

# Tests of what happens to each frame answer every frame, however fast they arrive (a loaded
# test machine would otherwise answer only the newest of a burst); no frame is too old for them.
EVERY = {"answer_policy": AnswerPolicy.EVERY, "max_waiting_frames": 256, "max_answer_age_ms": 60_000.0}


@pytest.fixture(scope="module")
def model_path(graphsim_model_path):
    return graphsim_model_path


@pytest.fixture(scope="module")
def predictor(model_path):
    return Predictor(model_path)


@pytest.fixture
def port():
    return free_tcp_port()


def publisher(session, key):
    pub = declare_publisher(session, key)
    assert wait_for_subscriber(pub, 10.0), f"no subscriber matched {key}"
    return pub


def test_stream_and_annotate_give_identical_predictions(tmp_path, predictor, model_path, port):
    log = write_log(tmp_path / "scene.mcap", frames=40, pedestrians=6, objects=16)
    summary = annotate_file(log, tmp_path / "annotated.mcap", AnnotateOptions(model_path=str(model_path)))
    annotated = [m.message for m in iter_log(tmp_path / "annotated.mcap", topics=[TOPIC_CROSSING])]
    assert summary.frames == 40 and len(annotated) == 40
    with stream(predictor, port, **EVERY) as (server, collector):
        result = replay(log, ReplayConfig(vehicle="car", speed=20.0, zenoh=loopback_settings(port, listen=False)))
        assert result.frames == 40 and result.map_published
        streamed = collector.wait_for("car", 40)
        assert server.status()["dropped_total"] == 0
    assert len(streamed) == 40
    assert sum(len(m.pedestrians) for m in streamed) > 100  # real predictions, not empty answers
    for a, s in zip(annotated, streamed, strict=True):
        assert a.SerializeToString(deterministic=True) == s.SerializeToString(deterministic=True)


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_no_message_lost_8_vehicles_10hz_10s(predictor, port):
    # 10 s at 10 Hz: 800 frames, each answered and checked by timestamp (as exact as a longer run)
    vehicles, frames = 8, 100
    scenes = {
        f"car{i}": [m.SerializeToString() for m in synthetic_scene(2, 6, frames, seed=i)] for i in range(vehicles)
    }
    with stream(predictor, port, default_map=grid_lane_map(), **EVERY) as (server, collector):
        client = collector.session
        pubs = {v: publisher(client, f"graphsim/{v}/tracks") for v in scenes}
        start = time.perf_counter()
        for k in range(frames):
            delay = start + k * 0.1 - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            for v, pub in pubs.items():
                pub.put(scenes[v][k])
        for v in scenes:
            collector.wait_for(v, frames, timeout_s=30.0)
        # An answer is counted just after it is published: it can arrive here before the count.
        wait_until(lambda: server.status()["predictions_published"] == vehicles * frames)
        total = server.status()
        per_vehicle = [json.loads(r.ok.payload.to_bytes()) for r in client.get("graphsim/*/status", timeout=5.0)]
    assert sorted(s["vehicle"] for s in per_vehicle) == sorted(scenes)
    assert all(s["predictions_published"] == frames for s in per_vehicle)
    expected_ts = [m.timestamp_ns for m in synthetic_scene(0, 0, frames)]
    for v in scenes:
        answers = collector.answers[v]
        assert [a.timestamp_ns for a in answers] == expected_ts, v
        assert sum(len(a.pedestrians) for a in answers) == 2 * (frames - 4)  # full window from frame 5 on
    assert total["frames_received"] == vehicles * frames
    assert total["predictions_published"] == vehicles * frames
    assert total["dropped"] == {}


@pytest.mark.parametrize("timing_attachment", [False, True])
def test_timing_attachment_carries_each_frames_server_instants(predictor, port, timing_attachment):
    scene = [m.SerializeToString() for m in synthetic_scene(3, 8, 8)]
    with stream(predictor, port, default_map=grid_lane_map(), timing_attachment=timing_attachment) as (_, collector):
        pub = publisher(collector.session, "graphsim/car/tracks")
        sent_ns = []
        for data in scene:
            sent_ns.append(time.monotonic_ns())
            pub.put(data)
            time.sleep(0.02)
        assert len(collector.wait_for("car", len(scene))) == len(scene)
        done_ns = time.monotonic_ns()
        attachments = list(collector.attachments["car"])
    if not timing_attachment:
        assert attachments == [None] * len(scene)
        return
    timings = [ServerTiming.from_bytes(a) for a in attachments]  # also checks the instants' order
    for t, sent in zip(timings, sent_ns, strict=True):
        assert sent < t.received_ns and t.published_ns < done_ns  # one host clock for both processes
        compute_ms = (t.computed_ns - t.dequeued_ns) / 1e6
        assert 0 < t.decode_ms + t.preprocess_ms + t.inference_ms + t.encode_ms <= compute_ms
        assert 0 < t.compute_cpu_ms <= compute_ms + 0.5  # CPU time <= wall time (+ the CPU clock's grain)
    # The 5th frame completes the first window: from there on the model runs on 3 pedestrians.
    assert min(t.inference_ms for t in timings[4:]) > max(t.inference_ms for t in timings[:4])


def test_bad_messages_are_survived_and_counted(predictor, port):
    good = list(synthetic_scene(3, 8, 12))
    rng = np.random.default_rng(7)
    random_blobs = [rng.bytes(64) for _ in range(5)]
    whole = good[6].SerializeToString()
    truncated = [whole[:-3], whole[: len(whole) // 2]]
    nan_frame = pb.TrackedObjects()
    nan_frame.CopyFrom(good[6])
    nan_frame.objects[0].x = math.nan
    far_frame = pb.TrackedObjects()
    far_frame.CopyFrom(good[6])
    far_frame.objects[1].y = 1e300  # finite, but float32 model inputs would overflow to inf
    huge = pb.TrackedObjects(timestamp_ns=good[6].timestamp_ns, ego=good[6].ego)
    for i in range(100_000):
        o = huge.objects.add()
        o.CopyFrom(good[6].objects[i % 8])
        o.track_id = f"h{i}"
    too_many = synthetic_scene(0, 2500, 1, start_ns=good[6].timestamp_ns)[0]
    assert huge.ByteSize() > StreamConfig().max_payload_bytes
    assert too_many.ByteSize() < StreamConfig().max_payload_bytes

    with stream(predictor, port, default_map=grid_lane_map(), **EVERY) as (server, collector):
        client = collector.session
        pub = publisher(client, "graphsim/bad/tracks")
        for m in good[:6]:
            pub.put(m.SerializeToString())
        collector.wait_for("bad", 6)
        bad = [nan_frame.SerializeToString(), far_frame.SerializeToString(), huge.SerializeToString()]
        for blob in [*random_blobs, *truncated, *bad]:
            pub.put(blob)
        pub.put(good[5].SerializeToString())  # duplicate
        pub.put(good[3].SerializeToString())  # out of order (0.2 s back)
        pub.put(too_many.SerializeToString())
        map_pub = publisher(client, "graphsim/bad/map")
        map_pub.put(b"\x0a\xff\xff\xff\xff\x0f")  # a length prefix running past the end
        map_pub.put(b"")  # decodes to an empty LaneMap: refused, the --map one stays
        for m in good[6:]:
            pub.put(m.SerializeToString())
        answers = collector.wait_for("bad", 12)
        assert wait_until(lambda: server.status()["maps_received"] == 2)
        vehicle = status(client, "graphsim/bad/status")
        process = status(client, "graphsim/status")

    expected_drops = {
        "malformed": 9,
        "payload_too_large": 1,
        "duplicate": 1,
        "out_of_order": 1,
        "oversized": 1,
        "bad_map": 2,
    }
    for s in (vehicle, process):
        assert s["dropped"] == expected_drops
        assert s["frames_received"] == 12 + 13
        assert s["maps_received"] == 2
        assert s["predictions_published"] == 12
    assert vehicle["last_error"].split(":")[0] in expected_drops
    assert process["vehicles"] == 1 and process["vehicle_ids"] == ["bad"]
    # Bad frames leave the state untouched: answers equal a state fed only the good frames.
    reference = VehicleState(predictor, grid_lane_map(), StreamConfig().state)
    assert [a.SerializeToString() for a in answers] == [reference.update(m).SerializeToString() for m in good]


def test_publisher_restart_is_picked_up(tmp_path, predictor, port):
    log = write_log(tmp_path / "scene.mcap", frames=25)
    config = ReplayConfig(vehicle="car", speed=20.0, zenoh=loopback_settings(port, listen=False))
    with stream(predictor, port, **EVERY) as (server, collector):
        assert replay(log, config).frames == 25
        first = list(collector.wait_for("car", 25))
        assert replay(log, config).frames == 25  # a new zenoh session, the log from its start
        both = collector.wait_for("car", 50)
        vehicle = server.vehicle_status("car")
    assert len(first) == 25 and len(both) == 50
    assert vehicle["restarts"] == 1 and vehicle["dropped"] == {}
    assert [m.SerializeToString() for m in both[25:]] == [m.SerializeToString() for m in first]


def _burst_until_accounted(server, collector, key, frames) -> dict:
    """Publish ``frames`` in one burst, far faster than the worker, and wait until every frame is answered
    or counted as dropped (the worker may still be running the last dequeued frame); the final status."""
    pub = publisher(collector.session, key)
    for data in frames:
        pub.put(data)

    def accounted() -> bool:
        st = server.status()
        skipped = st["stale"] + st["expired"] + st["dropped"].get("queue_full", 0) + st["dropped"].get("shed", 0)
        return st["predictions_published"] + skipped == len(frames)

    assert wait_until(accounted), server.status()
    return server.status()


def test_queue_overflow_is_counted_not_buffered(predictor, port):
    frames = [m.SerializeToString() for m in synthetic_scene(10, 40, 60)]
    with stream(predictor, port, default_map=grid_lane_map(), queue_size=2) as (server, collector):
        total = _burst_until_accounted(server, collector, "graphsim/burst/tracks", frames)
        answers = collector.wait_for("burst", total["predictions_published"])
    assert total["frames_received"] == 60
    assert total["dropped"].get("queue_full", 0) > 0
    assert len(answers) == total["predictions_published"]


def test_queued_bytes_are_capped(predictor, port):
    frames = [m.SerializeToString() for m in synthetic_scene(10, 40, 60)]
    size = max(len(f) for f in frames)
    cap = 3 * size + size // 2  # about three frames fit
    with stream(predictor, port, default_map=grid_lane_map(), max_payload_bytes=size + 64, max_queued_bytes=cap) as (
        server,
        collector,
    ):
        total = _burst_until_accounted(server, collector, "graphsim/bytes/tracks", frames)
    assert total["frames_received"] == 60
    assert total["dropped"].get("queue_full", 0) > 0
    assert total["queued_bytes"] == 0


def test_only_the_newest_waiting_frame_is_answered_and_the_skipped_ones_feed_the_history(predictor, port):
    scene = list(synthetic_scene(10, 40, 60))
    frames = [m.SerializeToString() for m in scene]
    overrides = {"max_waiting_frames": 64, "max_answer_age_ms": 60_000.0}
    with stream(predictor, port, default_map=grid_lane_map(), **overrides) as (server, collector):
        total = _burst_until_accounted(server, collector, "graphsim/newest/tracks", frames)
        answers = collector.wait_for("newest", total["predictions_published"])
    # A burst far faster than the worker: some frames waited behind newer ones of the vehicle.
    assert total["stale"] > 0 and total["dropped"] == {} and total["expired"] == 0
    assert total["predictions_published"] + total["stale"] == 60 == total["frames_received"]
    assert answers[-1].timestamp_ns == scene[-1].timestamp_ns  # the newest frame is always answered
    # Each answer is what a state fed every frame gives: the skipped frames went into the history.
    reference = VehicleState(predictor, grid_lane_map(), StreamConfig().state)
    expected = {m.timestamp_ns: reference.update(m).SerializeToString() for m in scene}
    assert sum(len(a.pedestrians) for a in answers) > 0
    for a in answers:
        assert a.SerializeToString() == expected[a.timestamp_ns]


def test_a_bursting_neighbour_costs_a_calm_vehicle_no_frame(predictor, port):
    calm = [m.SerializeToString() for m in synthetic_scene(2, 6, 20, seed=1)]
    burst = [m.SerializeToString() for m in synthetic_scene(10, 40, 1500, seed=2)]
    with stream(predictor, port, default_map=grid_lane_map()) as (server, collector):
        client = collector.session
        calm_pub, burst_pub = publisher(client, "graphsim/calm/tracks"), publisher(client, "graphsim/burst/tracks")

        def flood() -> None:
            for data in burst:
                burst_pub.put(data)

        burster = threading.Thread(target=flood)
        burster.start()
        for data in calm:
            calm_pub.put(data)
            time.sleep(0.1)
        burster.join()
        collector.wait_for("calm", 20)

        calm_status = server.vehicle_status("calm")  # now: an idle vehicle is evicted later
        burst_status: dict = {}

        def burst_settled() -> bool:  # every burst frame is answered or counted in the burst's own status
            st = server.vehicle_status("burst")  # None while the burst's id is not (or no longer) held
            if st is not None:
                burst_status.clear()
                burst_status.update(st)
            keys = ("predictions_published", "stale", "expired", "dropped_total")
            return bool(burst_status) and sum(burst_status[k] for k in keys) == 1500

        wait_until(burst_settled, timeout_s=60.0)
    # The calm vehicle's frames never wait behind the burst: each is answered, none stale or too old.
    # No calm frame is lost or answered later than max_answer_age_ms (the burst alone would take
    # seconds to answer). On a loaded machine a round may outlast the calm vehicle's frame period,
    # and then its newer frame is answered in place of the older one (stale, never lost).
    assert calm_status["predictions_published"] + calm_status["stale"] == 20 == calm_status["frames_received"]
    assert calm_status["dropped"] == {} and calm_status["expired"] == 0
    assert calm_status["predictions_published"] >= 10, calm_status
    answered = burst_status["predictions_published"]
    skipped = burst_status["stale"] + burst_status["expired"] + burst_status["dropped_total"]
    # frames refused or shed before the burst's id was held count in its status too
    assert 0 < answered < 1500 and answered + skipped == 1500, burst_status


def test_a_map_flood_changes_the_map_at_most_once_a_second_and_the_last_one_wins(predictor, port):
    maps = []
    for k in range(30):
        m = grid_lane_map()
        m.lanes[0].centerline[0].x += 1e-3 * (k + 1)  # 30 distinct valid maps
        maps.append(m.SerializeToString())
    frames = [m.SerializeToString() for m in synthetic_scene(2, 4, 30, rate_hz=20.0)]
    with stream(predictor, port, min_map_interval_s=1.0) as (server, collector):
        client = collector.session
        map_pub, tracks_pub = publisher(client, "graphsim/mf/map"), publisher(client, "graphsim/mf/tracks")
        start = time.monotonic()
        for map_bytes, data in zip(maps, frames, strict=True):
            map_pub.put(map_bytes)
            tracks_pub.put(data)
            time.sleep(0.05)
        elapsed_s = time.monotonic() - start
        # The last map waits for its turn (at most a second), then is used even though no frame follows.
        assert wait_until(lambda: not server.vehicle_status("mf")["map_waiting"])
        vehicle = server.vehicle_status("mf")
    assert vehicle["maps_received"] == 30 and vehicle["dropped"] == {}
    assert vehicle["map_changes"] + vehicle["maps_superseded"] == 30
    assert 2 <= vehicle["map_changes"] <= 2 + math.ceil(elapsed_s)
    assert vehicle["predictions_published"] + vehicle["stale"] + vehicle["expired"] == 30


def test_a_restarted_stream_recovers_the_map_from_a_running_replay(tmp_path, predictor, port):
    log = write_log(tmp_path / "scene.mcap", frames=60)  # 6 s at the recorded rate: time to reconnect
    config = ReplayConfig(vehicle="car", zenoh=loopback_settings(port, listen=False))
    with stream(predictor, port) as (first, collector):
        runner = threading.Thread(target=replay, args=(log, config))
        runner.start()
        collector.wait_for("car", 5)
        assert first.vehicle_status("car")["has_map"]
    try:
        with stream(predictor, port) as (second, collector):  # zenoh reconnects the replay by itself
            answers = collector.wait_for("car", 10)
            vehicle = second.vehicle_status("car")
    finally:
        runner.join(10)
    assert vehicle["has_map"] and vehicle["maps_received"] == 1
    assert any(a.pedestrians for a in answers)


def test_a_map_published_before_the_frames_is_used_for_all_of_them(predictor, port):
    """Map and tracks share one subscriber: a map cannot fall behind the frames sent after it."""
    frames = [m.SerializeToString() for m in synthetic_scene(2, 4, 6)]
    map_bytes = grid_lane_map().SerializeToString()
    vehicles = [f"m{i}" for i in range(10)]
    with stream(predictor, port, **EVERY) as (server, collector):
        client = collector.session
        pubs = {
            v: (publisher(client, f"graphsim/{v}/map"), publisher(client, f"graphsim/{v}/tracks")) for v in vehicles
        }
        for map_pub, tracks_pub in pubs.values():
            map_pub.put(map_bytes)
            for data in frames:
                tracks_pub.put(data)
        answers = {v: collector.wait_for(v, 6) for v in vehicles}
        total = server.status()
    assert total["frames_without_map"] == 0 and total["dropped"] == {}
    for v in vehicles:
        assert [len(a.pedestrians) for a in answers[v]] == [0, 0, 0, 0, 2, 2], v


def test_frames_before_the_map_are_answered_and_history_kept(predictor, port):
    frames = list(synthetic_scene(2, 4, 10))
    with stream(predictor, port, **EVERY) as (server, collector):
        client = collector.session
        pub = publisher(client, "graphsim/late/tracks")
        for m in frames[:3]:
            pub.put(m.SerializeToString())
        collector.wait_for("late", 3)
        map_pub = publisher(client, "graphsim/late/map")
        map_pub.put(grid_lane_map().SerializeToString())
        assert wait_until(lambda: (server.vehicle_status("late") or {}).get("has_map"))
        for m in frames[3:]:
            pub.put(m.SerializeToString())
        answers = collector.wait_for("late", 10)
        vehicle = server.vehicle_status("late")
    assert [len(a.pedestrians) for a in answers] == [0, 0, 0, 0, 2, 2, 2, 2, 2, 2]
    assert vehicle["frames_without_map"] == 3 and vehicle["maps_received"] == 1


def test_a_missing_map_is_fetched_from_the_map_queryable(predictor, port):
    frames = list(synthetic_scene(2, 4, 10))
    map_bytes = grid_lane_map().SerializeToString()
    with stream(predictor, port, **EVERY) as (server, collector):
        client = collector.session
        queryable = client.declare_queryable("graphsim/q/map", lambda q: q.reply("graphsim/q/map", map_bytes))
        pub = publisher(client, "graphsim/q/tracks")
        pub.put(frames[0].SerializeToString())  # no map yet: answered empty, and the map is asked for
        assert wait_until(lambda: (server.vehicle_status("q") or {}).get("has_map"))
        for m in frames[1:]:
            pub.put(m.SerializeToString())
        answers = collector.wait_for("q", 10)
        vehicle = server.vehicle_status("q")
        queryable.undeclare()
    assert [len(a.pedestrians) for a in answers] == [0, 0, 0, 0, 2, 2, 2, 2, 2, 2]
    assert vehicle["frames_without_map"] == 1 and vehicle["maps_received"] == 1


def test_new_vehicles_are_capped_idle_ones_evicted_and_tracks_capped(predictor, port):
    with stream(
        predictor,
        port,
        default_map=grid_lane_map(),
        max_vehicles=2,
        max_new_vehicles=1,
        # Long enough that "a" is surely still held when "c" arrives (a loaded machine), short
        # enough to wait for: eviction runs about twice a second.
        idle_eviction_s=2.0,
        new_vehicle_idle_s=1.0,
        state=StateConfig(max_objects_per_frame=10, max_tracks=11),
        **EVERY,
    ) as (server, collector):
        client = collector.session
        for v in ("a", "b"):
            pub = publisher(client, f"graphsim/{v}/tracks")
            for k, m in enumerate(synthetic_scene(1, 10, 5)):
                for i, o in enumerate(m.objects):
                    o.track_id = f"{k}-{i}"  # ten fresh tracks every frame
                pub.put(m.SerializeToString())
            collector.wait_for(v, 5)
        assert server.vehicle_status("a")["tracks"] <= 11
        assert server.vehicle_status("a")["established"]
        # Two one-frame vehicles beyond the two established ones: each is answered, the second
        # takes the first's place among the new vehicles.
        for v in ("c", "d"):
            publisher(client, f"graphsim/{v}/tracks").put(synthetic_scene(1, 2, 1)[0].SerializeToString())
            assert len(collector.wait_for(v, 1)) == 1
        assert server.status()["evicted_new_vehicles"] == 1
        assert server.status()["vehicle_ids"] == ["a", "b", "d"]
        assert wait_until(lambda: server.status()["vehicles"] == 0, timeout_s=10.0)
        assert server.status()["evicted_vehicles"] == 3
        assert server.status()["dropped"] == {}


def test_a_flood_of_one_frame_ids_does_not_lock_out_a_real_vehicle(predictor, port):
    frames = [m.SerializeToString() for m in synthetic_scene(2, 4, 10)]
    one_frame = synthetic_scene(1, 2, 1)[0].SerializeToString()
    with stream(predictor, port, default_map=grid_lane_map(), max_vehicles=4, max_new_vehicles=4) as (
        server,
        collector,
    ):
        client = collector.session
        flood_key = "graphsim/flood{}/tracks"
        stop = threading.Event()

        def flood() -> None:
            k = 0
            while not stop.is_set():
                client.put(flood_key.format(k), one_frame)  # a fresh id every time, as a churning source
                k += 1
                time.sleep(0.001)

        flooder = threading.Thread(target=flood)
        flooder.start()
        try:
            assert wait_until(lambda: server.status()["evicted_new_vehicles"] >= 20)
            pub = publisher(client, "graphsim/real/tracks")
            for data in frames:
                pub.put(data)
                time.sleep(0.1)
            collector.wait_for("real", 10, timeout_s=5.0)
            answers = collector.wait_for("real", 9)
            real = server.vehicle_status("real")
        finally:
            stop.set()
            flooder.join()
        total = server.status()
    # The real vehicle's first frame competes with the flood's for the few places of vehicles not
    # seen before and may be refused (counted in its own status); from its second frame on it is
    # established: every frame is answered and predictions start with its fifth answer (its sixth
    # if it was forgotten once after its first frame, to make room for the flood's newcomers).
    counts = [len(a.pedestrians) for a in answers]
    assert len(counts) >= 9 and counts[:4] == [0] * 4 and counts[4] in (0, 2) and set(counts[5:]) == {2}, counts
    assert real["established"] and real["evicted_while_new"] <= 1
    # Each frame answered or, at most the first, refused and counted in its own status (an answer
    # given before it was forgotten once is not in the status of its second admission).
    assert len(answers) + real["dropped"].get("queue_full", 0) == 10, real
    assert total["vehicles"] <= 4 + 4 and total["evicted_new_vehicles"] >= 20


@pytest.mark.parametrize("workers", [1, 2])
def test_new_vehicles_get_their_turns_at_most_new_vehicles_per_s_and_a_second_message_establishes(
    predictor, port, workers
):
    frames = [m.SerializeToString() for m in synthetic_scene(1, 2, 2)]
    ids = [f"n{k}" for k in range(12)]
    overrides = {"max_new_vehicles": 2, "new_vehicles_per_s": 0.01, "workers": workers}
    with stream(predictor, port, default_map=grid_lane_map(), **overrides) as (server, collector):
        client = collector.session
        for v in ids:  # apart: without the rate each would be served before the next arrives
            client.put(f"graphsim/{v}/tracks", frames[0])
            time.sleep(0.02)
        answered = 2 * workers  # the first max_new_vehicles of each worker at once; then one turn in 100 s

        def settled() -> bool:
            st = server.status()
            return st["frames_received"] + st["queue_depth"] == len(ids) and st["predictions_published"] == answered

        assert wait_until(settled)
        time.sleep(0.5)
        first = server.status()
        # The rest wait for a turn in the new vehicles' places or were refused, counted.
        assert first["predictions_published"] == answered and first["queue_depth"] <= 2 * workers
        assert first["dropped"] == {"queue_full": len(ids) - answered - first["queue_depth"]}
        for v in ids:  # a second message: established, served whatever the new vehicles' turns
            if v not in first["vehicle_ids"]:
                client.put(f"graphsim/{v}/tracks", frames[1])
        assert wait_until(lambda: all(collector.count(v) >= 1 for v in ids))
        assert wait_until(lambda: server.status()["queue_depth"] == 0)
        late = [server.vehicle_status(v) for v in ids if v not in first["vehicle_ids"]]
    assert all(s["established"] and s["predictions_published"] == 1 for s in late), late


def test_status_of_unknown_vehicle_is_an_error_reply(predictor, port):
    with stream(predictor, port) as (_, collector):
        replies = list(collector.session.get("graphsim/nobody/status", timeout=5.0))
    assert len(replies) == 1 and replies[0].ok is None
    assert "not held" in replies[0].err.payload.to_string()


def test_load_map_from_protobuf_mcap_and_garbage(tmp_path):
    pb_path = tmp_path / "map.pb"
    pb_path.write_bytes(grid_lane_map().SerializeToString())
    assert load_map(pb_path) == grid_lane_map()
    assert load_map(write_log(tmp_path / "log.mcap", frames=2)) == grid_lane_map()
    with pytest.raises(GraphsimInputError, match="no '/graphsim/map'"):
        load_map(write_log(tmp_path / "nomap.mcap", frames=2, with_map=False))
    (tmp_path / "junk").write_bytes(b"\x0a\xff\xff\xff\xff\x0f")
    with pytest.raises(GraphsimInputError, match="junk"):
        load_map(tmp_path / "junk")
    with pytest.raises(GraphsimInputError, match="cannot open"):
        load_map(tmp_path / "missing.pb")


def test_cli_flags_override_config_file(tmp_path):
    import argparse

    cfg = tmp_path / "stream.json"
    cfg.write_text(json.dumps({"prefix": "fleet", "max_vehicles": 3, "zenoh": {"listen": ["tcp/0.0.0.0:7447"]}}))
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    config = stream_config_from_args(
        parser.parse_args(["--config", str(cfg), "--max-vehicles", "5", "--connect", "tcp/10.0.0.1:7447"])
    )
    assert config.prefix == "fleet" and config.max_vehicles == 5 and not config.timing_attachment
    assert stream_config_from_args(parser.parse_args(["--timing-attachment"])).timing_attachment
    assert config.zenoh.listen == ("tcp/0.0.0.0:7447",) and config.zenoh.connect == ("tcp/10.0.0.1:7447",)
    # The state's fields live in "state" (one home: StateConfig); the flags keep their names.
    cfg.write_text(json.dumps({"state": {"max_tracks": 5000, "idle_timeout_s": 3.0}}))
    config = stream_config_from_args(
        parser.parse_args(["--config", str(cfg), "--max-tracks-per-vehicle", "6000", "--restart-after-backward-s", "4"])
    )
    assert config.state == StateConfig(max_tracks=6000, idle_timeout_s=3.0, restart_after_backward_s=4.0)
    assert stream_config_from_args(parser.parse_args(["--workers", "3"])).workers == 3
    assert stream_config_from_args(parser.parse_args(["--new-vehicles-per-s", "2.5"])).new_vehicles_per_s == 2.5
    with pytest.raises(GraphsimInputError, match="'new_vehicles_per_s' must be > 0"):
        StreamConfig(new_vehicles_per_s=0.0)
    assert stream_config_from_args(parser.parse_args(["--workers", "auto"])).workers == len(os.sched_getaffinity(0))
    # A key of an older config file is refused with the key that replaced it.
    cfg.write_text(json.dumps({"max_tracks_per_vehicle": 5000}))
    with pytest.raises(GraphsimInputError, match=r"'max_tracks_per_vehicle' is now 'state\.max_tracks'"):
        stream_config_from_args(parser.parse_args(["--config", str(cfg)]))
    cfg.write_text(json.dumps({"max_vehicle": 3}))
    with pytest.raises(GraphsimInputError, match="max_vehicle"):
        stream_config_from_args(parser.parse_args(["--config", str(cfg)]))
    with pytest.raises(GraphsimInputError, match="max_tracks"):
        StreamConfig(state=StateConfig(max_objects_per_frame=100, max_tracks=50))
    with pytest.raises(GraphsimInputError, match="max_queued_bytes"):
        StreamConfig(max_payload_bytes=1 << 20, max_queued_bytes=1 << 10)


def stream_executable() -> list[str]:
    exe = shutil.which("graphsim-stream", path=os.path.dirname(sys.executable))
    return [exe] if exe else [sys.executable, "-m", "graphsim.runtime.apps.stream_cli"]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_signal_gives_clean_exit(tmp_path, model_path, port, signum):
    map_path = tmp_path / "map.pb"
    map_path.write_bytes(grid_lane_map().SerializeToString())
    cmd = [
        *stream_executable(),
        *("--listen", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting", "--no-gossip"),
        *("--model", str(model_path), "--map", str(map_path), "--status-every-s", "0.2"),
    ]
    log_path = tmp_path / "stream.log"
    with open(log_path, "wb") as log_file:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=log_file)
    collector = None
    try:
        collector = Collector(port, connect_timeout_s=60.0)
        pub = publisher(collector.session, "graphsim/sig/tracks")
        for m in synthetic_scene(1, 3, 6):
            pub.put(m.SerializeToString())
            time.sleep(0.1)  # at the frame rate: a burst would get only its newest frame answered
        assert len(collector.wait_for("sig", 6)) == 6
        # The periodic status line (every 0.2 s) reports the six answers.
        assert wait_until(lambda: "vehicles=1 tracks=4 frames=6 published=6 dropped=0 " in log_path.read_text()), (
            log_path.read_text()
        )
        proc.send_signal(signum)
        proc.wait(timeout=20)
        assert proc.returncode == 0, log_path.read_text()
        assert "stopped cleanly" in log_path.read_text()
    finally:
        if collector is not None:
            collector.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_zenoh_config_file_sets_the_endpoints(tmp_path, predictor, port):
    cfg = tmp_path / "zenoh.json5"
    cfg.write_text(
        "{ // zenoh JSON5\n"
        f'  listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},\n'
        "  scouting: { multicast: { enabled: false }, gossip: { enabled: false } },\n"
        "}\n"
    )
    config = StreamConfig(zenoh=ZenohSettings(config_file=str(cfg)))
    with StreamServer(config, predictor, grid_lane_map()):
        collector = Collector(port)
        try:
            pub = publisher(collector.session, "graphsim/cfg/tracks")
            pub.put(synthetic_scene(1, 2, 1)[0].SerializeToString())
            assert len(collector.wait_for("cfg", 1)) == 1
        finally:
            collector.close()


def test_bad_zenoh_config_is_a_clean_error(tmp_path, predictor):
    bad = tmp_path / "zenoh.json5"
    bad.write_text("{ mode: ")
    server = StreamServer(StreamConfig(zenoh=ZenohSettings(config_file=str(bad))), predictor)
    with pytest.raises(GraphsimInputError, match=r"zenoh\.json5"):
        server.start()


@pytest.mark.parametrize("module", ["graphsim.tools.bench.zenoh_bench"])
def test_stream_modules_import_without_heavy_dependencies(module):
    from tests.test_package import BLOCK_HEAVY

    code = BLOCK_HEAVY + f"import {module}\nprint('ok')"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"
