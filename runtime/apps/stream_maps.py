"""The lane maps of the stream core's vehicles: a map message waits its turn (at most one change
per ``min_map_interval_s``, a newer one superseding a waiting one, the held one ignored), and a
vehicle answered without a map asks ``<prefix>/<vehicle>/map`` for one.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from google.protobuf.message import DecodeError

from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_queues import QueuedMessage
from graphsim.runtime.apps.stream_status import Counters
from graphsim.runtime.apps.stream_vehicles import VehicleRecord
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.proto import pb


class StreamMaps:
    """The vehicles' maps of a :class:`~graphsim.runtime.apps.stream_core.StreamCore` (its ``maps``).

    Args:
        config: The stream's settings (``min_map_interval_s``, ``map_query_interval_s``).
        lock: The core's lock (guards its counters, its vehicle table and each vehicle's map fields).
        totals: The core's process-wide counters.
        vehicles: The core's vehicle table (read under ``lock``).
        count_drop: Counts a vehicle's dropped message (``(vehicle, reason, error)``).
        request_map: Sends the map query of a vehicle id (the transport's; a worker process asks its parent).
    """

    def __init__(
        self,
        config: StreamConfig,
        lock: threading.Lock,
        totals: Counters,
        vehicles: dict[str, VehicleRecord],
        count_drop: Callable[[VehicleRecord, DropReason, str], None],
        request_map: Callable[[str], None],
    ) -> None:
        self._config = config
        self._lock = lock
        self._totals = totals
        self._vehicles = vehicles
        self._count_drop = count_drop
        self._request_map = request_map

    def take(self, v: VehicleRecord, m: QueuedMessage) -> None:
        """A map message: ignored if it is the one held or waiting, else it waits for its turn."""
        with self._lock:
            for c in (self._totals, v.counters):
                c.maps_received += 1
            if m.payload in (v.map_bytes, v.waiting_map):
                return
            if v.waiting_map is not None:
                for c in (self._totals, v.counters):
                    c.maps_superseded += 1
            v.waiting_map = m.payload
        self.apply_waiting(v, time.monotonic())

    def apply_waiting(self, v: VehicleRecord, now_s: float) -> None:
        """Use the vehicle's waiting map if ``min_map_interval_s`` has passed since its last change."""
        data = v.waiting_map
        if data is None or now_s - v.map_changed_s < self._config.min_map_interval_s:
            return
        lane_map = pb.LaneMap()
        try:
            lane_map.ParseFromString(data)
            v.state.set_map(lane_map)
        except (DecodeError, GraphsimInputError) as exc:
            v.waiting_map = None
            self._count_drop(v, DropReason.BAD_MAP, f"vehicle '{v.name}' map of {len(data)} bytes: {exc}")
            return
        with self._lock:  # status sees the map either waiting or changed, never neither
            v.waiting_map = None
            v.map_bytes = data
            v.map_changed_s = now_s
            for c in (self._totals, v.counters):
                c.map_changes += 1

    def apply_all_waiting(self, now_s: float) -> None:
        """Maps held back by the interval are used once it has passed, even if no frame follows."""
        with self._lock:
            waiting = [v for v in self._vehicles.values() if v.waiting_map is not None]
        for v in waiting:
            self.apply_waiting(v, now_s)

    def ask_for(self, v: VehicleRecord) -> None:
        """Query ``<prefix>/<vehicle>/map`` (non-blocking, at most once per ``map_query_interval_s``);
        a reply arrives like a map sample."""
        now_s = time.monotonic()
        if now_s - v.map_query_s < self._config.map_query_interval_s:
            return
        v.map_query_s = now_s
        self._request_map(v.name)
