"""No graphsim process phones home: onnxruntime's telemetry is off before onnxruntime loads.

Without ``ORT_DISABLE_TELEMETRY`` onnxruntime writes a device id and an event database under
``$HOME/.cache/Microsoft/DeveloperTools/.onnxruntime/`` when its first session is created, and
resolves its collector's host name about 10 s later. These tests run real graphsim processes
with a fresh ``HOME`` and the variable removed from their environment, and check that nothing
is written outside the output paths and (under strace) that no DNS query is sent.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from graphsim.runtime.inference.predictor import default_model_path
from graphsim.runtime.io.zenoh_keys import free_tcp_port
from graphsim.tools.bench.scenes import grid_lane_map
from tests.runtime.zenoh_helpers import write_log


def clean_env(home: Path) -> dict[str, str]:
    """The test's environment without the telemetry switch, with ``home`` as HOME and no XDG cache."""
    env = {k: v for k, v in os.environ.items() if k not in ("ORT_DISABLE_TELEMETRY", "XDG_CACHE_HOME")}
    env["HOME"] = str(home)
    return env


def files_under(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.mark.parametrize("package", ["graphsim.runtime", "graphsim.train", "graphsim.export", "graphsim.tools"])
def test_importing_any_graphsim_package_first_keeps_onnxruntime_quiet(tmp_path, package):
    home = tmp_path / "home"
    home.mkdir()
    code = (
        f"import {package}\n"
        "import onnxruntime as ort\n"
        f"ort.InferenceSession({str(default_model_path())!r}, providers=['CPUExecutionProvider'])\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], env=clean_env(home), capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert files_under(home) == []


def test_annotate_writes_only_its_output(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    log = write_log(tmp_path / "in" / "scene.mcap", frames=8)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "graphsim.runtime.apps.cli", "annotate", str(log), "-o", str(out / "annotated.mcap")]
    result = subprocess.run(cmd, env=clean_env(home), capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert files_under(home) == []
    assert files_under(out) == ["annotated.mcap"]


def _dns_or_remote_calls(trace: str) -> list[str]:
    """strace lines that send to port 53 or reach a non-loopback IPv4/IPv6 address."""
    bad = []
    for line in trace.splitlines():
        if "htons(53)" in line:
            bad.append(line)
            continue
        for addr in re.findall(r'inet_addr\("([0-9.]+)"\)', line):
            if not addr.startswith("127.") and addr != "0.0.0.0":
                bad.append(line)
        for addr in re.findall(r'inet_pton\(AF_INET6, "([^"]+)"', line):
            if addr not in ("::1", "::"):
                bad.append(line)
    return bad


@pytest.mark.slow
@pytest.mark.timeout(120)
@pytest.mark.skipif(
    shutil.which("strace") is None or shutil.which("timeout") is None,
    reason="needs strace (to see the process's socket calls) and coreutils' timeout",
)
def test_stream_process_sends_no_dns_query_and_writes_nothing(tmp_path):
    """graphsim-stream with only --listen on loopback, traced for longer than onnxruntime's first lookup."""
    home = tmp_path / "home"
    home.mkdir()
    map_path = tmp_path / "map.pb"
    map_path.write_bytes(grid_lane_map().SerializeToString())
    trace = tmp_path / "trace.txt"
    cmd = [
        "strace",
        *("-f", "-qq", "-e", "trace=connect,sendto,sendmsg,sendmmsg,bind", "-o", str(trace)),
        # SIGTERM after 14 s (onnxruntime's first lookup came about 10 s after start-up); the
        # stream's exit status passes through timeout and strace.
        *("timeout", "--preserve-status", "-s", "TERM", "14"),
        *(sys.executable, "-m", "graphsim.runtime.apps.stream_cli"),
        *("--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--map", str(map_path)),
    ]
    result = subprocess.run(cmd, env=clean_env(home), capture_output=True, text=True, timeout=90, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "stopped cleanly" in result.stderr
    text = trace.read_text()
    assert "bind(" in text  # the trace saw the process's own listening socket
    assert _dns_or_remote_calls(text) == []
    assert "224.0.0.224" not in text  # no multicast scouting
    assert files_under(home) == []
    assert files_under(tmp_path) == sorted(["home", "map.pb", "trace.txt"])
