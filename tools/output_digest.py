"""Digest of what graphsim writes for fixed inputs, to show a refactor changed no output byte.

``python -m graphsim.tools.output_digest LOG.mcap... [--model default] [--stream] [--folder DIR]``
prints JSON: the sha256 of ``graphsim annotate``'s output for each log (with the Foxglove channel),
with ``--stream`` the sha256 of the answers ``graphsim-stream`` publishes while ``graphsim replay``
plays each log over loopback zenoh (answer payloads in arrival order, which is frame order for
one vehicle), and with ``--folder`` the sha256 of every file under a folder (what ``graphsim sim``
or ``graphsim convert`` wrote). Only the command lines are used, so the same script digests two
checkouts of different layouts: run it in each and compare the JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# the console scripts of this interpreter's environment: the same names in every layout
BIN = Path(sys.executable).parent


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def folder_digest(folder: Path) -> dict[str, str]:
    """sha256 of every file under ``folder``, by its path relative to it (sorted)."""
    return {p.relative_to(folder).as_posix(): _sha256(p) for p in sorted(folder.rglob("*")) if p.is_file()}


def _cli(*args: str) -> list[str]:
    return [str(BIN / "graphsim"), *args]


def annotate_digest(log: Path, model: str, work: Path) -> str:
    """sha256 of ``graphsim annotate LOG --foxglove`` with ``model``."""
    out = work / f"{log.stem}.{model}.annotated.mcap"
    subprocess.run(_cli("annotate", str(log), "-o", str(out), "--model", model, "--foxglove", "--no-progress"),
                   check=True, capture_output=True)  # fmt: skip
    return _sha256(out)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def stream_digest(log: Path, model: str, timeout_s: float = 120.0) -> dict[str, Any]:
    """sha256 over the answers of a loopback ``graphsim-stream`` to ``graphsim replay LOG``."""
    import zenoh

    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    scouting = ["--no-multicast-scouting", "--no-gossip"]
    # every frame answered, however loaded the machine: a digest compares outputs, not freshness
    every = ["--answer-policy", "every", "--max-answer-age-ms", "1e9", "--max-waiting-frames", "100000"]
    server = subprocess.Popen(
        [str(BIN / "graphsim-stream"), "--listen", endpoint, *scouting, *every, "--model", model],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    answers: list[bytes] = []
    lock = threading.Lock()
    try:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("scouting/gossip/enabled", "false")
        session = zenoh.open(conf)

        def on_answer(sample: Any) -> None:
            with lock:
                answers.append(sample.payload.to_bytes())

        sub = session.declare_subscriber("graphsim/digest/crossing", on_answer)
        deadline = time.monotonic() + timeout_s
        while not any(r.ok is not None for r in session.get("graphsim/status", timeout=0.5)):
            if time.monotonic() > deadline or server.poll() is not None:
                raise RuntimeError("graphsim-stream did not answer its status query")
        subprocess.run(_cli("replay", str(log), "--vehicle", "digest", "--connect", endpoint, *scouting,
                            "--no-progress", "--wait-subscriber-s", "30"), check=True, capture_output=True)  # fmt: skip
        time.sleep(2.0)  # the last answers are in flight
        sub.undeclare()
        session.close()
    finally:
        server.terminate()
        server.wait(timeout=30)
    digest = hashlib.sha256()
    for payload in answers:
        digest.update(len(payload).to_bytes(8, "little") + payload)
    return {"answers": len(answers), "sha256": digest.hexdigest()}


def main(argv: Sequence[str] | None = None) -> int:
    """Print the digest JSON of the given logs."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.output_digest", description=__doc__)
    parser.add_argument("logs", nargs="*", type=Path, metavar="LOG.mcap")
    parser.add_argument("--model", action="append", default=None, help="shipped model or .onnx (repeatable)")
    parser.add_argument("--stream", action="store_true", help="also digest the stream's answers to a replay")
    parser.add_argument(
        "--folder", type=Path, action="append", default=[], help="digest every file under this folder (repeatable)"
    )
    args = parser.parse_args(argv)
    if not args.logs and not args.folder:
        parser.error("give LOG.mcap files, --folder DIR, or both")
    missing = [str(f) for f in args.folder if not f.is_dir()]
    if missing:
        parser.error(f"--folder: not a folder: {', '.join(missing)}")
    os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")
    models = args.model or ["default", "default-int8"]
    report: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for log in args.logs:
            entry: dict[str, Any] = {}
            for model in models:
                entry[f"annotate:{model}"] = annotate_digest(log, model, Path(tmp))
                if args.stream:
                    entry[f"stream:{model}"] = stream_digest(log, model)
            report[str(log)] = entry
    for folder in args.folder:
        report[f"folder:{folder}"] = folder_digest(folder)
    print(json.dumps(report, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
