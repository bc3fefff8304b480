"""Per-vehicle waiting messages of ``graphsim-stream``, served round robin.

Transport threads :meth:`VehicleQueues.put` raw messages; the worker takes one *round* at a time:
every vehicle with something waiting, in the order the vehicles became ready (a vehicle that is
served goes to the back), each with its waiting messages in arrival order. So one vehicle's burst
cannot delay another vehicle by more than one round, and the worker can answer only each
vehicle's newest frame (the older ones still feed its history).

Bounds: at most ``max_messages`` messages and ``max_bytes`` payload bytes wait in all (a message
beyond them is refused), and at most ``max_frames_per_vehicle`` tracks frames per vehicle: a
newer frame then pushes out the vehicle's oldest waiting frame (it is *shed*: returned to the
caller, never read), since a frame that many periods old cannot be answered in time.

Messages are put as *known* (a vehicle the caller has seen before) or *new*. New ones may take
at most ``max_new_messages`` places, and a round serves at most ``new_per_round`` new vehicles
(oldest first), so a flood of one-message ids costs each round a bounded amount of work and
cannot fill the queue in front of known vehicles. With ``new_per_s``, new vehicles are also served
at most that many a second (after a first ``max_new_messages`` at once): a churn of fresh ids
then gets that much compute, not all the idle time between the known vehicles' rounds (where, on
a few shared cores, it takes the CPU their next round needs); the rest wait for a turn and, once
their places are taken, are refused. A known message of a vehicle waiting as new makes it known.

Nothing here knows the transport: a message is a kind, a vehicle id, payload bytes and its
arrival time.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

from graphsim.runtime.common.errors import GraphsimInputError


class MessageKind(enum.Enum):
    """What a waiting message carries."""

    TRACKS = "tracks"
    MAP = "map"


@dataclass(frozen=True)
class QueuedMessage:
    """One message handed from a transport thread to the worker.

    Attributes:
        kind: Tracks frame or lane map.
        vehicle: The vehicle id.
        payload: The raw protobuf bytes.
        received_ns: ``time.monotonic_ns()`` at arrival.
    """

    kind: MessageKind
    vehicle: str
    payload: bytes
    received_ns: int


class PutResult(enum.Enum):
    """Outcome of :meth:`VehicleQueues.put`."""

    QUEUED = "queued"
    FULL = "full"  # max_messages or max_bytes reached: the message was not queued


class VehicleQueues:
    """Bounded per-vehicle FIFOs with round-robin rounds (thread-safe).

    Args:
        max_messages: Messages waiting in all.
        max_bytes: Payload bytes waiting in all.
        max_frames_per_vehicle: Tracks frames waiting per vehicle; a newer one sheds the oldest.
        max_new_messages: Places of new vehicles' messages (default ``max_messages``).
        new_per_round: New vehicles served per round at most (``None``: all waiting).
        new_per_s: New vehicles served per second at most, after ``max_new_messages`` at once
            (``None``: no rate bound).
        clock: Seconds, monotonic (the rate's clock).
    """

    def __init__(
        self,
        max_messages: int,
        max_bytes: int,
        max_frames_per_vehicle: int,
        max_new_messages: int | None = None,
        new_per_round: int | None = None,
        new_per_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.max_new_messages = max_messages if max_new_messages is None else max_new_messages
        self.new_per_round = new_per_round
        if min(max_messages, max_bytes, max_frames_per_vehicle, self.max_new_messages, new_per_round or 1) < 1:
            raise GraphsimInputError(
                f"queue bounds must be >= 1: {max_messages=}, {max_bytes=}, {max_frames_per_vehicle=}, "
                f"{max_new_messages=}, {new_per_round=}"
            )
        if new_per_s is not None and not new_per_s > 0:
            raise GraphsimInputError(f"new_per_s must be > 0, got {new_per_s}")
        self.new_per_s = new_per_s
        self._clock = clock
        self._new_turns = float(self.max_new_messages)  # turns of new vehicles available now (new_per_s)
        self._new_turns_s = clock()  # when _new_turns was last brought up to date
        self.max_messages = max_messages
        self.max_bytes = max_bytes
        self.max_frames_per_vehicle = max_frames_per_vehicle
        self._ready: OrderedDict[str, deque[QueuedMessage]] = OrderedDict()  # known, in order of becoming ready
        self._ready_new: OrderedDict[str, deque[QueuedMessage]] = OrderedDict()
        self._new_messages = 0
        self._frames: dict[str, int] = {}  # waiting tracks frames per ready vehicle
        self._messages = 0
        self._bytes = 0
        self._cond = threading.Condition()

    @property
    def depth(self) -> int:
        """Messages waiting."""
        with self._cond:
            return self._messages

    @property
    def queued_bytes(self) -> int:
        """Payload bytes waiting."""
        with self._cond:
            return self._bytes

    def put(self, message: QueuedMessage, known: bool = True) -> tuple[PutResult, QueuedMessage | None]:
        """Queue ``message`` behind its vehicle's waiting ones.

        Args:
            message: The message.
            known: Whether the caller has seen the vehicle before (see the module docstring).

        Returns:
            The outcome, and the vehicle's oldest waiting tracks frame if this one shed it.
        """
        size = len(message.payload)
        with self._cond:
            if known and message.vehicle in self._ready_new:  # promoted, its waiting messages with it
                moved = self._ready_new.pop(message.vehicle)
                self._new_messages -= len(moved)
                self._ready[message.vehicle] = moved
            is_new = message.vehicle in self._ready_new or (not known and message.vehicle not in self._ready)
            if is_new and self._new_messages >= self.max_new_messages:
                return PutResult.FULL, None
            table = self._ready_new if is_new else self._ready
            waiting = table.get(message.vehicle)
            shed = None
            if (
                message.kind is MessageKind.TRACKS
                and waiting is not None
                and self._frames[message.vehicle] >= self.max_frames_per_vehicle
            ):
                shed = next(m for m in waiting if m.kind is MessageKind.TRACKS)
            freed_messages, freed_bytes = (0, 0) if shed is None else (1, len(shed.payload))
            if (
                self._messages - freed_messages >= self.max_messages
                or self._bytes - freed_bytes + size > self.max_bytes
            ):
                return PutResult.FULL, None
            if shed is not None:
                waiting.remove(shed)
                self._frames[message.vehicle] -= 1
                self._messages -= 1
                self._bytes -= freed_bytes
            elif is_new:
                self._new_messages += 1
            if waiting is None:
                waiting = table[message.vehicle] = deque()
                self._frames[message.vehicle] = 0
            waiting.append(message)
            if message.kind is MessageKind.TRACKS:
                self._frames[message.vehicle] += 1
            self._messages += 1
            self._bytes += size
            self._cond.notify()
        return PutResult.QUEUED, shed

    def take_round(
        self, timeout_s: float, max_frames_per_vehicle: int | None = None
    ) -> list[tuple[str, list[QueuedMessage]]]:
        """Every ready vehicle's waiting messages, in round-robin order; ``[]`` after ``timeout_s`` idle.

        Args:
            timeout_s: How long to wait for a first message.
            max_frames_per_vehicle: Take at most this many tracks frames per vehicle (and the maps
                before them; the rest wait for a later round). ``None``: all.
        """
        deadline = self._clock() + timeout_s
        with self._cond:
            while True:
                new_turns = self._new_turns_now()
                if self._ready or (self._ready_new and new_turns):
                    break
                left = deadline - self._clock()
                if left <= 0:
                    return []
                self._cond.wait(min(left, self._next_new_turn_s()))
            new = list(self._ready_new)[:new_turns]
            if self.new_per_s is not None:
                self._new_turns -= len(new)
            out = []
            for vehicle in [*self._ready, *new]:
                table = self._ready if vehicle in self._ready else self._ready_new
                waiting = table[vehicle]
                taken: list[QueuedMessage] = []
                frames = 0
                while waiting:
                    if waiting[0].kind is MessageKind.TRACKS:
                        if max_frames_per_vehicle is not None and frames == max_frames_per_vehicle:
                            break
                        frames += 1
                    taken.append(waiting.popleft())
                self._frames[vehicle] -= frames
                self._messages -= len(taken)
                self._bytes -= sum(len(m.payload) for m in taken)
                if table is self._ready_new:
                    self._new_messages -= len(taken)
                if waiting:
                    table.move_to_end(vehicle)  # served: to the back of the next round
                else:
                    del table[vehicle]
                    del self._frames[vehicle]
                out.append((vehicle, taken))
            return out

    def servable_in_s(self) -> float:
        """Seconds until a round would serve something (0: now; ``inf``: nothing waits)."""
        with self._cond:
            if self._ready or (self._ready_new and self._new_turns_now()):
                return 0.0
            return self._next_new_turn_s()

    def _new_turns_now(self) -> int:
        """New vehicles a round may serve now (called with ``_cond`` held)."""
        per_round = len(self._ready_new) if self.new_per_round is None else self.new_per_round
        if self.new_per_s is None:
            return per_round
        now_s = self._clock()
        earned = (now_s - self._new_turns_s) * self.new_per_s
        self._new_turns = min(float(self.max_new_messages), self._new_turns + earned)
        self._new_turns_s = now_s
        return min(per_round, int(self._new_turns))

    def _next_new_turn_s(self) -> float:
        """Seconds until a new vehicle waiting could be served (``inf``: none waits; ``_cond`` held)."""
        if not self._ready_new:
            return math.inf
        if self.new_per_s is None:
            return 0.0
        return max(0.0, (1.0 - self._new_turns) / self.new_per_s)
