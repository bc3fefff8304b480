"""``graphsim annotate --engine ray`` on a real local Ray (one per module: Ray starts slowly)."""

import json
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from graphsim.runtime.apps.annotate import annotate_file
from graphsim.runtime.apps.annotate_options import AnnotateOptions, Engine, LogStatus
from graphsim.runtime.apps.annotate_pool import annotate_many
from graphsim.runtime.apps.fleet import import_ray
from graphsim.runtime.common.errors import MissingExtraError
from tests.runtime.apps.test_annotate import write_log
from tests.runtime.apps.test_annotate_signals import EXIT_WAIT_S, alive, long_log, start_annotate, wait_for

RAY_FRAMES = 400  # a log a Ray worker is still writing a second after its partial appears


@pytest.fixture(scope="module")
def local_ray():
    ray = import_ray()
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        logging_level=logging.WARNING,
        log_to_driver=False,
    )
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def options(graphsim_model_path):
    return AnnotateOptions(model_path=str(graphsim_model_path))


def statuses(summary):
    return {Path(o.input).name: o.status for o in summary.logs}


def writers_of(path: Path) -> list[int]:
    """Pids of the processes that hold ``path`` open."""
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) == str(path) for fd in (proc / "fd").iterdir()):
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


def test_ray_writes_the_same_bytes_fails_a_bad_log_alone_and_resumes(tmp_path, local_ray, options):
    logs = [write_log(tmp_path / f"log{i}.mcap", frames=12, seed=i, extras=i == 0) for i in range(3)]
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(logs[0].read_bytes()[:-300])
    ref, _ = annotate_many(logs, tmp_path / "ref", options, workers=1, show_progress=False)
    summary, failures = annotate_many([*logs, bad], tmp_path / "out", options, engine=Engine.RAY, show_progress=False)
    assert [f.input for f in failures] == [str(bad)] and "broken.mcap: corrupt or truncated" in failures[0].error
    assert statuses(summary) == {
        "log0.mcap": LogStatus.DONE,
        "log1.mcap": LogStatus.DONE,
        "log2.mcap": LogStatus.DONE,
        "broken.mcap": LogStatus.FAILED,
    }
    assert summary.frames == ref.frames == 36
    for log in logs:
        assert (tmp_path / "out" / log.name).read_bytes() == (tmp_path / "ref" / log.name).read_bytes()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["log0.mcap", "log1.mcap", "log2.mcap"]

    # Rerun: current outputs are checked and kept, the bad log fails again; change one input.
    mtimes = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "out").iterdir()}
    write_log(logs[1], frames=12, seed=7)
    summary, failures = annotate_many([*logs, bad], tmp_path / "out", options, engine=Engine.RAY, show_progress=False)
    assert statuses(summary) == {
        "log0.mcap": LogStatus.SKIPPED,
        "log1.mcap": LogStatus.DONE,
        "log2.mcap": LogStatus.SKIPPED,
        "broken.mcap": LogStatus.FAILED,
    }
    assert {o.detail for o in summary.logs if o.status is LogStatus.DONE} == {"output was made from another input"}
    assert (tmp_path / "out" / "log0.mcap").stat().st_mtime_ns == mtimes["log0.mcap"]
    fresh = annotate_file(logs[1], tmp_path / "fresh.mcap", options).outputs[0]
    assert (tmp_path / "out" / "log1.mcap").read_bytes() == Path(fresh).read_bytes()
    assert summary.to_dict()["logs"][3]["status"] == "failed"


def test_a_ray_worker_killed_mid_log_is_retried_and_the_output_is_whole(tmp_path, local_ray, options):
    logs = [long_log(tmp_path / f"long{i}.mcap", seed=i, frames=RAY_FRAMES) for i in range(2)]
    out = tmp_path / "out"
    result = {}

    def run():
        result["value"] = annotate_many(logs, out, options, engine=Engine.RAY, show_progress=False)

    driver = threading.Thread(target=run)
    driver.start()
    try:
        partial = out / "long0.mcap.partial"
        writers: list[int] = []
        wait_for(lambda: writers.extend(writers_of(partial)) or writers, 90, "a Ray worker writing long0.mcap")
        (victim,) = writers
        os.kill(victim, signal.SIGKILL)
        wait_for(lambda: not alive(victim), 10, "the killed worker to go")
    finally:
        driver.join(timeout=180)
    assert not driver.is_alive()
    summary, failures = result["value"]
    assert failures == []
    assert statuses(summary) == {"long0.mcap": LogStatus.DONE, "long1.mcap": LogStatus.DONE}
    assert sorted(p.name for p in out.iterdir()) == ["long0.mcap", "long1.mcap"]
    reference = annotate_file(logs[0], tmp_path / "ref.mcap", options).outputs[0]
    assert (out / "long0.mcap").read_bytes() == Path(reference).read_bytes()


def test_ctrl_c_of_a_ray_run_leaves_no_partial_and_the_rerun_completes_the_set(
    tmp_path, local_ray, options, graphsim_model_path
):
    logs = [long_log(tmp_path / f"long{i}.mcap", seed=i, frames=RAY_FRAMES // 2) for i in range(2)]
    out = tmp_path / "out"
    args = [*logs, "-o", out, "--model", graphsim_model_path, "--engine", "ray", "--workers", "2"]
    proc = start_annotate(args, tmp_path)
    try:
        wait_for(lambda: any(out.glob("*.partial")), 120, "a partial output")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=EXIT_WAIT_S + 30)  # + Ray's own shutdown
    finally:
        proc.kill()
    assert proc.returncode == 130, err.decode()
    assert not list(out.glob("*.partial"))
    summary, failures = annotate_many(logs, out, options, engine=Engine.RAY, show_progress=False)
    assert failures == []
    assert set(statuses(summary).values()) <= {LogStatus.DONE, LogStatus.SKIPPED}
    annotate_many(logs, tmp_path / "ref", options, workers=2, show_progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["long0.mcap", "long1.mcap"]
    for log in logs:
        assert (out / log.name).read_bytes() == (tmp_path / "ref" / log.name).read_bytes()


def test_the_ray_engine_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what an install without graphsim[fleet] sees
    with pytest.raises(MissingExtraError, match=r"graphsim\[fleet\]"):
        import_ray()


def test_the_edge_runtime_never_imports_ray(tmp_path, graphsim_model_path):
    src = write_log(tmp_path / "in.mcap", frames=6, extras=False)
    code = (
        "import sys\n"
        "from graphsim.runtime.apps.cli import main\n"
        "import graphsim.runtime.apps.stream, graphsim.runtime.apps.replay\n"
        f"assert main(['annotate', {str(src)!r}, {str(tmp_path / 'a')!r}, '-o', {str(tmp_path / 'out')!r}, "
        f"'--model', {str(graphsim_model_path)!r}, '--no-progress']) == 1\n"
        "assert 'ray' not in sys.modules, 'ray was imported'\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120, text=True)
    assert done.returncode == 0, done.stderr


def test_graphsim_prepare_on_ray_fills_the_cache_train_reads_with_the_same_windows(tmp_path, local_ray, capsys):
    from graphsim.runtime.apps.cli import main
    from graphsim.runtime.preprocessing.config import PreprocessConfig
    from graphsim.train.data.windows import prepare_dataset
    from tests.train.synth import write_dataset

    data_dir = write_dataset(tmp_path / "data", num_logs=3, num_pedestrians=4, seed=3)
    cache = tmp_path / "cache"
    assert (
        main(["prepare", "--data", str(data_dir), "--cache-dir", str(cache), "--engine", "ray", "--no-progress"]) == 0
    )
    report = json.loads(capsys.readouterr().out)
    assert Path(report["cache"]).is_file() and report["stats"]["logs"] == 3
    here = prepare_dataset(data_dir, PreprocessConfig(), progress=False)  # no cache: prepared in this process
    hit = prepare_dataset(data_dir, PreprocessConfig(), cache_dir=cache, progress=False)  # what train reads
    assert hit.cache_key == here.cache_key == report["cache_key"]
    assert hit.preprocess == here.preprocess and hit.splits.keys() == here.splits.keys()
    for split, ws in here.splits.items():
        for name, arr in ws.to_arrays("").items():
            assert np.array_equal(hit.splits[split].to_arrays("")[name], arr), (split, name)
