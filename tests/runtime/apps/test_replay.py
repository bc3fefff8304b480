"""graphsim replay over real zenoh on loopback: raw bytes, map first, pacing, errors."""

import json
import threading
import time

import pytest
from mcap.reader import make_reader

from graphsim.runtime.apps import cli
from graphsim.runtime.apps.replay import ReplayConfig, replay
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.mcap_log import TOPIC_MAP, TOPIC_TRACKS
from graphsim.runtime.io.zenoh_keys import open_session
from tests.runtime.zenoh_helpers import free_tcp_port, loopback_settings, write_log

pytestmark = pytest.mark.timeout(60)


class Listener:
    """The subscriber side: listens on the port and records (key leaf, payload, arrival time)."""

    def __init__(self, port: int, vehicle: str = "v1") -> None:
        self.session = open_session(loopback_settings(port, listen=True))
        self.lock = threading.Lock()
        self.samples: list[tuple[str, bytes, float]] = []
        self._sub = self.session.declare_subscriber(f"graphsim/{vehicle}/*", self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.samples.append(
                (str(sample.key_expr).rsplit("/", 1)[1], sample.payload.to_bytes(), time.perf_counter())
            )

    def wait_for(self, n: int, timeout_s: float = 10.0) -> list[tuple[str, bytes, float]]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.samples) >= n:
                    break
            time.sleep(0.01)
        with self.lock:
            return list(self.samples)

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


@pytest.fixture
def port():
    return free_tcp_port()


@pytest.fixture
def listener(port):
    listener = Listener(port)
    yield listener
    listener.close()


def raw_messages(path, topic):
    with open(path, "rb") as f:
        return [bytes(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def config(port, **kw):
    return ReplayConfig(vehicle="v1", zenoh=loopback_settings(port, listen=False), **kw)


def test_replay_publishes_the_raw_bytes_map_first(tmp_path, port, listener):
    log = write_log(tmp_path / "log.mcap", frames=15)
    summary = replay(log, config(port, speed=10.0))
    received = listener.wait_for(16)
    assert summary.frames == 15 and summary.map_published and summary.subscriber_matched
    assert [leaf for leaf, _, _ in received] == ["map"] + ["tracks"] * 15
    assert received[0][1] == raw_messages(log, TOPIC_MAP)[0]
    assert [data for _, data, _ in received[1:]] == raw_messages(log, TOPIC_TRACKS)


@pytest.mark.parametrize("speed", [1.0, 4.0])
def test_replay_keeps_the_recorded_rate_times_speed(tmp_path, port, listener, speed):
    log = write_log(tmp_path / "log.mcap", frames=12)  # 10 Hz: 1.1 s of log time
    start = time.perf_counter()
    summary = replay(log, config(port, speed=speed))
    elapsed_s = time.perf_counter() - start
    assert len(listener.wait_for(13)) == 13
    assert summary.log_span_s == pytest.approx(1.1)
    # Never faster than asked (timed from outside too); the upper bound only rules out ignoring --speed.
    assert summary.wall_s >= 1.1 / speed - 1e-3
    assert elapsed_s >= 1.1 / speed
    if speed > 1:
        assert summary.wall_s < 1.1


def test_replay_answers_map_queries_while_it_runs(tmp_path, port, listener):
    log = write_log(tmp_path / "log.mcap", frames=12)
    runner = threading.Thread(target=replay, args=(log, config(port)))
    runner.start()
    try:
        listener.wait_for(1)  # the replay is connected and has published its map
        replies = [r.ok for r in listener.session.get("graphsim/v1/map", timeout=5.0) if r.ok is not None]
    finally:
        runner.join(10)
    assert [r.payload.to_bytes() for r in replies] == raw_messages(log, TOPIC_MAP)


def test_replay_of_a_log_without_map_publishes_tracks_only(tmp_path, port, listener):
    log = write_log(tmp_path / "log.mcap", frames=5, with_map=False)
    summary = replay(log, config(port, speed=50.0))
    received = listener.wait_for(5)
    assert not summary.map_published
    assert [leaf for leaf, _, _ in received] == ["tracks"] * 5


def test_replay_cli(tmp_path, port, listener, capsys):
    log = write_log(tmp_path / "log.mcap", frames=8)
    argv = ["replay", str(log), "--vehicle", "v1", "--speed", "20", "--connect", f"tcp/127.0.0.1:{port}"]
    argv += ["--no-multicast-scouting", "--no-gossip", "--no-progress"]
    assert cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["frames"] == 8 and out["map_published"] is True
    assert len(listener.wait_for(9)) == 9


def test_replay_of_a_corrupt_log_is_an_error(tmp_path, port, listener, capsys):
    log = write_log(tmp_path / "log.mcap", frames=40)
    data = log.read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(GraphsimInputError, match=r"broken\.mcap"):
        replay(broken, config(port, speed=50.0))
    assert cli.main(["replay", str(tmp_path / "missing.mcap"), "--vehicle", "v1", "--no-progress"]) == 2
    assert "missing.mcap" in capsys.readouterr().err


def test_replay_config_is_validated():
    with pytest.raises(GraphsimInputError, match="speed"):
        ReplayConfig(vehicle="v", speed=0.0)
    with pytest.raises(GraphsimInputError, match="vehicle id"):
        ReplayConfig(vehicle="a/b")
    with pytest.raises(GraphsimInputError, match="prefix"):
        ReplayConfig(vehicle="v", prefix="fleet/*")


def test_a_log_whose_tracks_do_not_read_fails_before_any_zenoh_session_opens(tmp_path, monkeypatch, capsys):
    log = write_log(tmp_path / "log.mcap", frames=40)
    opened = []
    monkeypatch.setattr("graphsim.runtime.apps.replay.open_session", lambda *a, **kw: opened.append(a))
    # The map reads, the "tracks" channel is another one's (the map's): refused before any wait.
    error = r"log\.mcap: channel '/graphsim/map' carries schema 'graphsim\.v1\.LaneMap'"
    with pytest.raises(GraphsimInputError, match=error):
        replay(log, config(free_tcp_port(), wait_subscriber_s=10.0, tracks_topic=TOPIC_MAP))
    argv = ["replay", str(log), "--vehicle", "v1", "--no-progress", "--wait-subscriber-s", "10"]
    assert cli.main([*argv, "--tracks-topic", TOPIC_MAP]) == 2
    assert "expected 'graphsim.v1.TrackedObjects'" in capsys.readouterr().err
    assert opened == []  # no session, so no wait for a subscriber
