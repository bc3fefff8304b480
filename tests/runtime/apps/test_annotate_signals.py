"""``graphsim annotate`` under SIGINT / SIGTERM / SIGKILL: real processes, real signals, bounded waits."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.writer import Writer

from graphsim.runtime.apps import annotate as annotate_module
from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.annotate_options import AnnotateOptions
from graphsim.runtime.apps.cli import main
from graphsim.runtime.io import mcap_log
from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.proto import pb
from graphsim.tools.bench.scenes import grid_lane_map, synthetic_scene

# Long enough that a log is still being written a few seconds after its .partial appears
# (≈ 5-15 ms per frame on a 2-core machine), short to write (≈ 0.3 s).
LONG_FRAMES = 1000
EXIT_WAIT_S = 20.0  # generous bound on a stop; the stops measured take well under 2 s


def long_log(path: Path, seed: int = 0, frames: int = LONG_FRAMES) -> Path:
    scene = synthetic_scene(6, 30, frames, seed=seed)
    with LogWriter(path) as w:
        w.write_map(grid_lane_map(), scene[0].timestamp_ns)
        for msg in scene:
            w.write_tracks(msg)
    return path


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


def start_annotate(args, tmp_path: Path) -> subprocess.Popen:
    env = dict(os.environ, ORT_DISABLE_TELEMETRY="1")
    return subprocess.Popen(
        [sys.executable, "-m", "graphsim.runtime.apps.cli", "annotate", *map(str, args), "--no-progress"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=tmp_path,
    )


def spawned_workers(parent_pid: int) -> list[int]:
    """Pids of the multiprocessing spawn children of ``parent_pid`` (not its resource tracker)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent_pid and b"spawn_main" in cmdline:
            pids.append(int(entry.name))
    return pids


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_to_one_input_stops_it_and_leaves_no_partial(tmp_path, graphsim_model_path, sig, code):
    src = long_log(tmp_path / "long.mcap")
    out = tmp_path / "out.mcap"
    proc = start_annotate([src, "-o", out, "--model", graphsim_model_path], tmp_path)
    try:
        wait_for(lambda: Path(str(out) + ".partial").exists(), 60, "the partial output")
        proc.send_signal(sig)
        sent = time.monotonic()
        _, err = proc.communicate(timeout=EXIT_WAIT_S)
        stopped_s = time.monotonic() - sent
    finally:
        proc.kill()
    assert proc.returncode == code, err.decode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.mcap"], f"left behind after {stopped_s:.1f} s"


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_to_a_pool_stops_the_workers_at_once_and_leaves_no_partial(tmp_path, graphsim_model_path, sig, code):
    srcs = [long_log(tmp_path / f"log{i}.mcap", seed=i) for i in range(2)]
    out = tmp_path / "out"
    proc = start_annotate([*srcs, "-o", out, "--model", graphsim_model_path, "--workers", "2"], tmp_path)
    try:
        partials = [out / f"log{i}.mcap.partial" for i in range(2)]
        wait_for(lambda: all(p.exists() for p in partials), 90, "both partial outputs")
        workers = spawned_workers(proc.pid)
        assert len(workers) == 2
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=EXIT_WAIT_S)
    finally:
        proc.kill()
    assert proc.returncode == code, err.decode()
    # Stopped mid-log: no log finished, nothing partial, no worker left running.
    assert list(out.iterdir()) == []
    assert not any(alive(pid) for pid in workers)


def test_sigkill_of_the_main_process_leaves_no_worker_that_renames_an_output(tmp_path, graphsim_model_path):
    srcs = [long_log(tmp_path / f"log{i}.mcap", seed=i) for i in range(2)]
    out = tmp_path / "out"
    args = [*srcs, "-o", out, "--model", graphsim_model_path, "--workers", "2"]
    proc = start_annotate(args, tmp_path)
    try:
        partials = [out / f"log{i}.mcap.partial" for i in range(2)]
        wait_for(lambda: all(p.exists() for p in partials), 90, "both partial outputs")
        workers = spawned_workers(proc.pid)
        assert len(workers) == 2
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=EXIT_WAIT_S)
        wait_for(lambda: not any(alive(pid) for pid in workers), EXIT_WAIT_S, "the orphaned workers to exit")
    finally:
        proc.kill()
        for pid in spawned_workers(proc.pid):
            os.kill(pid, signal.SIGKILL)
    # The workers died with their parent: no output was renamed into place afterwards.
    assert sorted(p.name for p in out.iterdir() if not p.name.endswith(".partial")) == []


def test_a_leftover_partial_is_removed_by_the_next_run(tmp_path, graphsim_model_path, capsys):
    from tests.runtime.apps.test_annotate import write_log

    good = write_log(tmp_path / "good.mcap", frames=6, extras=False)
    bad = tmp_path / "bad.mcap"  # no lane map: refused before its output is opened
    with LogWriter(bad) as w:
        for msg in synthetic_scene(1, 2, 3):
            w.write_tracks(msg)
    out = tmp_path / "out"
    out.mkdir()
    for name in ("good.mcap", "bad.mcap"):  # what a SIGKILLed run leaves
        (out / f"{name}.partial").write_bytes(b"half a log")
    code = main(
        ["annotate", str(good), str(bad), "-o", str(out), "--model", str(graphsim_model_path), "--workers", "1"]
    )
    assert code == 1  # bad.mcap fails, and its stale partial goes too
    assert sorted(p.name for p in out.iterdir()) == ["good.mcap"]
    (out / "good.mcap.partial").write_bytes(b"half a log")
    assert main(["annotate", str(good), "-o", str(out), "--model", str(graphsim_model_path), "--no-progress"]) == 0
    assert "1 skipped" in capsys.readouterr().out  # the output is current: skipped, the partial still removed
    assert sorted(p.name for p in out.iterdir()) == ["good.mcap"]


def test_skip_bad_frames_fails_a_log_whose_every_frame_is_refused(tmp_path, graphsim_model_path, capsys):
    src = tmp_path / "garbage.mcap"
    frames = synthetic_scene(2, 4, 20)
    with LogWriter(src) as w:
        w.write_map(grid_lane_map(), frames[0].timestamp_ns)
        channel = w.channel_id("/graphsim/tracks", pb.TrackedObjects.DESCRIPTOR)
        for i, msg in enumerate(frames):
            w.writer.add_message(channel, log_time=msg.timestamp_ns, data=b"\xff" * 7, publish_time=0, sequence=i)
    out = tmp_path / "out.mcap"
    code = main(["annotate", str(src), "-o", str(out), "--model", str(graphsim_model_path), "--skip-bad-frames"])
    captured = capsys.readouterr()
    assert code == 1
    assert "garbage.mcap: every one of the 20 tracks frames" in captured.err
    assert "malformed 20" in captured.err
    assert list(tmp_path.glob("out.mcap*")) == []


class _StoppedWhileOpening(Writer):
    """An mcap writer whose start is where a Ctrl-C lands: after the partial file was created."""

    def start(self, *args, **kwargs):
        raise KeyboardInterrupt


def test_a_stop_while_the_output_is_being_opened_leaves_no_partial(tmp_path, graphsim_model_path, monkeypatch):
    src = long_log(tmp_path / "short.mcap", frames=10)
    monkeypatch.setattr(annotate_module, "Writer", _StoppedWhileOpening)
    with pytest.raises(KeyboardInterrupt):
        annotate_file(src, tmp_path / "out.mcap", AnnotateOptions(model_path=graphsim_model_path))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.mcap"]


def test_a_stop_while_a_log_writer_opens_leaves_no_partial(tmp_path, monkeypatch):
    monkeypatch.setattr(mcap_log, "Writer", _StoppedWhileOpening)
    with pytest.raises(KeyboardInterrupt):
        LogWriter(tmp_path / "log.mcap")
    assert list(tmp_path.iterdir()) == []
