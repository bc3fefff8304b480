"""The publisher side that the stream benches share (``zenoh_bench``, ``stream_soak``, ``ros2_bench``).

A *wire* says which keys a vehicle's frames go to, how frames are encoded and how an answer is read
back: :class:`ProtobufWire` (graphsim's keys, ``graphsim.v1``) or :class:`Ros2Wire` (rmw_zenoh keys,
CDR). :func:`send_frames` is the paced publisher (every vehicle at the same instant, or each at its own
phase: :class:`Arrivals`), :class:`AnswerRecorder` the answer callback, and :func:`stream_cpu_s`
reads the stream's CPU from ``/proc``.
"""

from __future__ import annotations

import enum
import os
import random
import struct
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence, Sized
from pathlib import Path
from typing import Any, Protocol

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.zenoh_keys import (
    CROSSING,
    STATUS,
    TRACKS,
    ServerTiming,
    declare_publisher,
    query_status,
    vehicle_key,
    vehicle_of,
)
from graphsim.runtime.proto import pb


class Arrivals(enum.Enum):
    """When in each period the vehicles publish their frames."""

    ALIGNED = "aligned"  # all at the same instant: each worker owes all its vehicles' frames at once (worst case)
    INDEPENDENT = "independent"  # each at its own fixed phase within the period, as vehicles with their own clocks


def arrival_phases_s(vehicles: Sequence[str], arrivals: Arrivals, rate_hz: float, seed: int = 0) -> dict[str, float]:
    """Each vehicle's fixed offset within the ``1 / rate_hz`` period, s: 0 for every vehicle when
    ``aligned``; ``independent``: drawn uniformly in ``[0, period)`` per vehicle, the same for the same
    ``seed`` and vehicle list (the first vehicle's too: its offset only shifts its schedule)."""
    if arrivals is Arrivals.ALIGNED:
        return dict.fromkeys(vehicles, 0.0)
    rng = random.Random(seed)
    return {v: rng.uniform(0.0, 1.0 / rate_hz) for v in vehicles}


class Wire(Protocol):
    """Keys and payloads of one stream protocol."""

    answers_key: str

    def publishers(self, session: Any, vehicle: str) -> list[Any]:
        """The publishers of one vehicle's frame, in put order (the tracks last)."""
        ...

    def scene(self, frames: Sequence[pb.TrackedObjects]) -> list[tuple[bytes, ...]]:
        """Per frame one payload per publisher."""
        ...

    def answer(self, sample: Any, names: Sequence[str]) -> tuple[str, int, ServerTiming | None]:
        """(vehicle, frame stamp ns, server timing or ``None``) of an answer sample."""
        ...


class ProtobufWire:
    """graphsim's keys and ``graphsim.v1`` payloads."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.answers_key = f"{prefix}/*/{CROSSING}"

    def publishers(self, session: Any, vehicle: str) -> list[Any]:
        return [declare_publisher(session, vehicle_key(self.prefix, vehicle, TRACKS))]

    def scene(self, frames: Sequence[pb.TrackedObjects]) -> list[tuple[bytes, ...]]:
        return [(m.SerializeToString(),) for m in frames]

    def answer(self, sample: Any, names: Sequence[str]) -> tuple[str, int, ServerTiming | None]:
        answer = pb.CrossingPredictions.FromString(sample.payload.to_bytes())
        vehicle = vehicle_of(self.prefix, str(sample.key_expr), CROSSING)
        timing = None if sample.attachment is None else ServerTiming.from_bytes(sample.attachment.to_bytes())
        return vehicle, answer.timestamp_ns, timing


class Ros2Wire:
    """rmw_zenoh keys (domain 0) and CDR payloads: Odometry then TrackedObjects per frame."""

    def __init__(self) -> None:
        from graphsim.runtime.ros2 import types
        from graphsim.runtime.ros2.options import (
            TOPIC_AUTOWARE_KINEMATIC_STATE,
            TOPIC_AUTOWARE_TRACKS,
            TOPIC_ROS2_CROSSING,
        )
        from graphsim.runtime.ros2.rmw_zenoh import topic_key

        h = types.type_hash
        self._keys = [
            topic_key(0, TOPIC_AUTOWARE_KINEMATIC_STATE, types.ODOMETRY, h(types.ODOMETRY)),
            topic_key(0, TOPIC_AUTOWARE_TRACKS, types.TRACKED_OBJECTS, h(types.TRACKED_OBJECTS)),
        ]
        self.answers_key = topic_key(0, TOPIC_ROS2_CROSSING, types.CROSSING_PREDICTIONS, h(types.CROSSING_PREDICTIONS))

    def publishers(self, session: Any, _vehicle: str) -> list[Any]:
        return [declare_publisher(session, key) for key in self._keys]

    def scene(self, frames: Sequence[pb.TrackedObjects]) -> list[tuple[bytes, ...]]:
        return cdr_frames(frames)

    def answer(self, sample: Any, names: Sequence[str]) -> tuple[str, int, ServerTiming | None]:
        """(the one vehicle, header stamp, no timing: the attachment is rmw_zenoh's)."""
        sec, nanosec = struct.unpack_from("<iI", sample.payload.to_bytes(), 4)  # after the CDR header
        return names[0], sec * 1_000_000_000 + nanosec, None


def cdr_frames(frames: Sequence[pb.TrackedObjects]) -> list[tuple[bytes, ...]]:
    """Per frame the CDR ``(Odometry of its ego, Autoware TrackedObjects of its objects)``."""
    from graphsim.runtime.ros2 import convert, types

    return [
        (
            types.serialize(convert.odometry_message(f), types.ODOMETRY),
            types.serialize(convert.tracked_objects_message(f), types.TRACKED_OBJECTS),
        )
        for f in frames
    ]


class AnswerRecorder:
    """The bench's answer callback: when each answer arrived, and its server timing.

    Attributes:
        lock: Guards the two tables.
        received_ns: ``(vehicle, answer timestamp_ns) -> time.monotonic_ns()`` at arrival.
        server_timing: The same key -> the answer's :class:`ServerTiming` attachment, where it had one.
    """

    def __init__(self, wire: Wire, names: Sequence[str] = ()) -> None:
        self._wire = wire
        self._names = tuple(names)
        self.lock = threading.Lock()
        self.received_ns: dict[tuple[str, int], int] = {}
        self.server_timing: dict[tuple[str, int], ServerTiming] = {}

    def __call__(self, sample: Any) -> None:
        now_ns = time.monotonic_ns()
        vehicle, stamp_ns, timing = self._wire.answer(sample, self._names)
        with self.lock:
            self.received_ns[(vehicle, stamp_ns)] = now_ns
            if timing is not None:
                self.server_timing[(vehicle, stamp_ns)] = timing


def wait_for_stream(
    proc: subprocess.Popen, session: Any, prefix: str, startup_timeout_s: float, stderr_path: Path
) -> None:
    """Poll the stream's status key until it answers; refuse a stream that exits or stays silent."""
    deadline = time.monotonic() + startup_timeout_s
    status = None
    while status is None and time.monotonic() < deadline:
        if proc.poll() is not None:
            raise GraphsimInputError(f"graphsim-stream exited with {proc.returncode}: {stderr_path.read_text()}")
        status = query_status(session, f"{prefix}/{STATUS}", timeout_s=0.5)
    if status is None:
        raise GraphsimInputError(f"graphsim-stream did not answer within {startup_timeout_s} s")


def send_frames(
    publishers: dict[str, Sequence[Any]],
    scenes: dict[str, Sequence[Sequence[bytes]]],
    timestamps: Sequence[int],
    num_frames: int,
    rate_hz: float,
    sent_ns: dict[tuple[str, int], int],
    lock: threading.Lock,
    phases_s: Mapping[str, float] | None = None,
) -> list[float]:
    """Put frame k of every vehicle's scene at k / ``rate_hz`` s plus its phase, recording send times in ``sent_ns``.

    Args:
        publishers: Per vehicle, the publishers of its frame, in put order (the tracks last).
        scenes: Per vehicle, per frame one payload per publisher (at least ``num_frames`` frames).
        timestamps: The frames' ``timestamp_ns`` (the key of ``sent_ns`` with the vehicle).
        num_frames: Frames to send per vehicle.
        rate_hz: Frames per second per vehicle.
        sent_ns: Filled with ``(vehicle, timestamp_ns) -> time.monotonic_ns()`` just before the
            last payload of each frame (the tracks) is put.
        lock: Guards ``sent_ns``.
        phases_s: Per vehicle, its offset within the period, s (:func:`arrival_phases_s`);
            ``None``: every vehicle at 0, in ``publishers`` order.

    Returns:
        Per instant something was due (each period's one instant when aligned, each vehicle's
        frame when not), how much later than scheduled it went out, ms.
    """
    send_late_ms: list[float] = []
    period_s = 1.0 / rate_hz
    phases = phases_s or {}
    schedule = sorted(
        (k * period_s + phases.get(v, 0.0), i, k, v) for k in range(num_frames) for i, v in enumerate(publishers)
    )
    start_s = time.perf_counter()
    last_due_s = None
    for offset_s, _, k, v in schedule:
        due_s = start_s + offset_s
        if offset_s != last_due_s:
            delay_s = due_s - time.perf_counter()
            if delay_s > 0:
                time.sleep(delay_s)
            send_late_ms.append((time.perf_counter() - due_s) * 1e3)
            last_due_s = offset_s
        *before, (last_pub, last_data) = zip(publishers[v], scenes[v][k], strict=True)
        for p, data in before:
            p.put(data)
        with lock:
            sent_ns[(v, timestamps[k])] = time.monotonic_ns()
        last_pub.put(last_data)
    return send_late_ms


def wait_for_answers(sent: Sized, received: Sized, lock: threading.Lock, answer_timeout_s: float) -> None:
    """Wait until every sent frame is answered, or ``answer_timeout_s`` has passed.

    Args:
        sent: Frames sent so far (keyed by frame), filled by the publisher.
        received: Frames answered so far, filled by the answer callback under ``lock``.
        lock: Guards ``received``.
        answer_timeout_s: Longest wait, s.
    """
    wait_deadline = time.monotonic() + answer_timeout_s
    while time.monotonic() < wait_deadline:
        with lock:
            if len(received) >= len(sent):
                break
        time.sleep(0.01)


def stream_cpu_s(pid: int) -> dict[str, float] | None:
    """CPU time (user + system) so far of the stream process ``pid`` and of its child processes
    (the ``--workers`` processes), s; ``None`` where ``/proc`` cannot tell (not Linux, process gone)."""
    tick_hz = os.sysconf("SC_CLK_TCK")

    def stat(entry: Path) -> list[str]:
        return (entry / "stat").read_text().rsplit(")", 1)[1].split()

    try:
        own = stat(Path(f"/proc/{pid}"))
    except OSError:
        return None
    children = 0.0
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = stat(entry)
            except OSError:  # ended while listed
                continue
            if int(fields[1]) == pid:
                children += (int(fields[11]) + int(fields[12])) / tick_hz
    return {"parent": (int(own[11]) + int(own[12])) / tick_hz, "children": children}


def cpu_ms_per_frame(
    start: dict[str, float] | None, end: dict[str, float] | None, frames: int
) -> dict[str, float] | None:
    """The stream's CPU between two :func:`stream_cpu_s` readings per frame sent, ms (parent, children)."""
    if start is None or end is None or frames == 0:
        return None
    return {name: 1e3 * (end[name] - start[name]) / frames for name in ("parent", "children")}
