"""Settings of the live stream: :class:`StreamConfig` and :class:`AnswerPolicy`.

Loaded from JSON / YAML with ``configio.load_config`` (unknown keys refused) or built by
``graphsim-stream``'s flags; :mod:`graphsim.runtime.apps.stream` runs a server with them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import ClassVar

from graphsim.runtime.common.configio import check_above, check_at_least
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.state import StateConfig
from graphsim.runtime.io.zenoh_keys import ZenohSettings, check_prefix


class AnswerPolicy(enum.Enum):
    """Which accepted frames get an answer when several of a vehicle wait."""

    NEWEST = "newest"  # only the newest; the older ones feed the history and count as ``stale``
    EVERY = "every"  # every one, oldest first (a vehicle's backlog delays its answers)


@dataclass(frozen=True)
class StreamConfig:
    """Settings of :class:`StreamServer` (load from JSON / YAML with ``configio.load_config``).

    Attributes:
        prefix: Key prefix; the server listens on ``<prefix>/*/tracks`` and ``<prefix>/*/map``.
        zenoh: How to open the zenoh session.
        max_payload_bytes: Larger samples are dropped in the zenoh callback, before any copy.
        state: Each vehicle's history bounds and rules (objects per frame, tracks held, track
            idle timeout, restart on a backward time jump, ...): the
            :class:`~graphsim.runtime.inference.state.StateConfig` every vehicle's state is built
            with (key ``state`` in a config file; the flags ``--max-objects-per-frame``,
            ``--max-tracks-per-vehicle``, ``--track-idle-timeout-s`` and
            ``--restart-after-backward-s`` set its fields).
        max_vehicles: Established vehicles (ones that sent two messages or more) held at once.
        max_new_vehicles: Vehicles held that sent one message so far; a further newcomer takes
            the place of the least recently seen of them, so a flood of one-message ids can
            neither fill the table nor lock a real vehicle out.
        new_vehicles_per_s: New vehicles (one message so far) given a turn per second at most,
            after a first ``max_new_vehicles`` at once (per worker): a churn of fresh ids gets this
            much compute, not the idle time the established vehicles' next round needs; the rest
            wait for a turn and, once the new vehicles' queue places are taken, are refused
            (``queue_full``, counted for the id). A vehicle's second message makes it established.
        idle_eviction_s: An established vehicle without messages for this long (wall clock)
            is forgotten.
        new_vehicle_idle_s: A vehicle that sent one message is forgotten after this long.
        map_query_interval_s: While a vehicle has no map, ask ``<prefix>/<vehicle>/map`` for one
            (a zenoh get; ``graphsim replay`` answers it) at most this often. This recovers the
            map a publisher sent once before this process (re)started.
        min_map_interval_s: A vehicle's map changes at most this often (building one costs
            milliseconds on the answer path); a newer map waits, replacing any waiting one
            (``maps_superseded``). A vehicle's first map is used at once.
        answer_policy: Answer only each vehicle's newest waiting frame (default) or every frame.
        max_answer_age_ms: No answer is published later than this after its frame's arrival
            (checked when the frame is taken and again before publishing; counted ``expired``,
            the frame still feeds the history): an answer that late is worthless.
        max_waiting_frames: Tracks frames waiting per vehicle; a newer one sheds the oldest (``shed``).
        batch_inference: Run the frames of the vehicles served in one round through one
            onnxruntime call instead of one call each. Off by default: every vehicle then waits
            for the whole round's inference, and one vehicle's large graphs pad everyone's targets.
        queue_size: Messages waiting for the worker; more are dropped as ``queue_full``.
        max_queued_bytes: Payload bytes waiting for the worker; more are dropped as
            ``queue_full`` (``queue_size`` full-size payloads alone could hold gigabytes).
        latency_samples: Recent latencies kept per vehicle and process for the percentiles.
        intra_op_threads: onnxruntime intra-op threads.
        workers: Compute processes. 1: the rounds run on a thread of this process (no other
            process). N > 1: N worker processes, each with its own predictor and rounds; every
            vehicle belongs to one of them (balanced when first seen, then sticky), and the caps
            ``max_vehicles``, ``max_new_vehicles``, ``queue_size`` and ``max_queued_bytes`` hold
            per worker (:mod:`graphsim.runtime.apps.stream_workers`).
        timing_attachment: Attach a :class:`~graphsim.runtime.io.zenoh_keys.ServerTiming` to every
            answer (arrival, dequeue, compute-done and publish instants plus the stage times) so
            a publisher on the same host can split its end-to-end latency (``graphsim bench``).
    """

    prefix: str = "graphsim"
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    max_payload_bytes: int = 4 << 20
    state: StateConfig = field(default_factory=StateConfig)
    max_vehicles: int = 64
    max_new_vehicles: int = 16
    new_vehicles_per_s: float = 10.0
    idle_eviction_s: float = 30.0
    new_vehicle_idle_s: float = 2.0
    map_query_interval_s: float = 1.0
    min_map_interval_s: float = 1.0
    answer_policy: AnswerPolicy = AnswerPolicy.NEWEST
    max_answer_age_ms: float = 500.0
    max_waiting_frames: int = 4
    batch_inference: bool = False
    queue_size: int = 1024
    max_queued_bytes: int = 64 << 20
    latency_samples: int = 2048
    intra_op_threads: int = 1
    workers: int = 1
    timing_attachment: bool = False

    # Keys of earlier config files that now live in ``state``: refused with the new key's name.
    MOVED_KEYS: ClassVar[dict[str, str]] = {
        "max_objects_per_frame": "state.max_objects_per_frame",
        "max_tracks_per_vehicle": "state.max_tracks",
        "track_idle_timeout_s": "state.idle_timeout_s",
        "restart_after_backward_s": "state.restart_after_backward_s",
    }

    def __post_init__(self) -> None:
        check_prefix(self.prefix)
        counts = (
            "max_payload_bytes",
            "max_vehicles",
            "max_new_vehicles",
            "max_waiting_frames",
            "queue_size",
            "max_queued_bytes",
            "latency_samples",
            "intra_op_threads",
            "workers",
        )
        check_at_least(self, counts, 1, "stream config field")
        durations = ("idle_eviction_s", "new_vehicle_idle_s", "map_query_interval_s", "max_answer_age_ms")
        check_above(self, (*durations, "new_vehicles_per_s"), 0, "stream config field")
        if not self.min_map_interval_s >= 0:
            raise GraphsimInputError(
                f"stream config field 'min_map_interval_s' must be >= 0, got {self.min_map_interval_s}"
            )
        if self.max_queued_bytes < self.max_payload_bytes:
            raise GraphsimInputError(
                f"stream config field 'max_queued_bytes' ({self.max_queued_bytes}) must be >= "
                f"max_payload_bytes ({self.max_payload_bytes}) so a payload within the cap can be queued"
            )
