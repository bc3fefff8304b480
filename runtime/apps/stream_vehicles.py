"""What the stream core holds per vehicle: its record, what is remembered of an id it does not
hold, one frame to answer, and the decoder protocol of another wire format's frames."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

from graphsim.runtime.apps.stream_queues import QueuedMessage
from graphsim.runtime.apps.stream_status import Counters
from graphsim.runtime.inference.state import AcceptedFrame, VehicleState
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.runtime.preprocessing.tracks import FrameFields
from graphsim.runtime.proto import pb


class FrameDecoder(Protocol):
    """A vehicle's decoder of another wire format than ``graphsim.v1`` (the ROS 2 adapter's).

    Its frames enter the vehicle's state already decoded (:meth:`VehicleState.accept_fields`), and
    its answers leave as the message, never as protobuf bytes in between.
    """

    def decode(self, payload: bytes) -> FrameFields:
        """The frame of one payload.

        Raises:
            FrameRejectedError: The payload is refused (counted under its reason).
        """
        ...

    def encode(self, state: VehicleState, answer: pb.CrossingPredictions) -> bytes:
        """The payload of one answer (may add its own decode / encode time to ``state.last_timing``)."""
        ...


@dataclass
class Sighting:
    """What is remembered of a vehicle id, held or not."""

    messages: int = 0
    refused: int = 0  # messages refused (queue_full) while it was not held
    shed: int = 0  # its frames shed (shed) while it was not held
    evicted_while_new: int = 0


class VehicleRecord:
    """Everything held for one vehicle; created on its first message.

    Args:
        name: The vehicle id.
        state: Its predictor state.
        publisher: Where its answers go (``put(payload, attachment=...)``, ``undeclare()``).
        latency_samples: Latencies its counters keep.
        now_s: ``time.monotonic()`` of its first message.
        decoder: The adapter's decoder of its frames; ``None``: ``graphsim.v1`` protobuf.
    """

    def __init__(
        self,
        name: str,
        state: VehicleState,
        publisher: Any,
        latency_samples: int,
        now_s: float,
        decoder: FrameDecoder | None = None,
    ) -> None:
        self.name = name
        self.state = state
        self.publisher = publisher
        self.counters = Counters(latency_samples)
        self.map_bytes: bytes | None = None
        self.decoder = decoder
        self.last_seen_s = now_s
        self.map_query_s = -math.inf  # when the map was last asked for
        self.messages_seen = 0  # including those seen before it was last forgotten while new
        self.evicted_while_new = 0  # times it was forgotten to make room for a newcomer
        self.waiting_map: bytes | None = None  # a newer map held back by min_map_interval_s
        self.map_changed_s = -math.inf  # when its own map was last set (-inf: never)

    @property
    def established(self) -> bool:
        """Sent two messages or more (a one-message id may be a flood's)."""
        return self.messages_seen >= 2


@dataclass
class Job:
    """One frame to answer in a round."""

    vehicle: VehicleRecord
    message: QueuedMessage
    accepted: AcceptedFrame
    restarts_before: int
    inputs: GraphInputs | None = None
