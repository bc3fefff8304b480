"""The lane maps of the stream core's vehicles: a map message waits its turn (at most one change
per ``min_map_interval_s``, a newer one superseding a waiting one, the held one ignored), and a
vehicle answered without a map asks ``<prefix>/<vehicle>/map`` for one.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from google.protobuf.message import DecodeError

from graphsim.runtime.apps.stream_config import StreamConfig
from graphsim.runtime.apps.stream_queues import QueuedMessage
from graphsim.runtime.apps.stream_status import Counters
from graphsim.runtime.apps.stream_vehicles import VehicleRecord
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference.state import DropReason
from graphsim.runtime.io.zenoh_keys import MAP, vehicle_key
from graphsim.runtime.proto import pb


class StreamMaps:
    """The map rounds of :class:`~graphsim.runtime.apps.stream_core.StreamCore` (its base: the
    attributes declared here are the core's)."""

    config: StreamConfig
    _lock: threading.Lock
    _totals: Counters
    _vehicles: dict[str, VehicleRecord]
    _session: Any

    def _count(self, v: VehicleRecord, reason: DropReason, error: str) -> None:
        with self._lock:
            for c in (self._totals, v.counters):
                c.drop(reason, error)

    def _take_map(self, v: VehicleRecord, m: QueuedMessage) -> None:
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
        self._apply_waiting_map(v, time.monotonic())

    def _apply_waiting_map(self, v: VehicleRecord, now_s: float) -> None:
        """Use the vehicle's waiting map if ``min_map_interval_s`` has passed since its last change."""
        data = v.waiting_map
        if data is None or now_s - v.map_changed_s < self.config.min_map_interval_s:
            return
        lane_map = pb.LaneMap()
        try:
            lane_map.ParseFromString(data)
            v.state.set_map(lane_map)
        except (DecodeError, GraphsimInputError) as exc:
            v.waiting_map = None
            self._count(v, DropReason.BAD_MAP, f"vehicle '{v.name}' map of {len(data)} bytes: {exc}")
            return
        with self._lock:  # status sees the map either waiting or changed, never neither
            v.waiting_map = None
            v.map_bytes = data
            v.map_changed_s = now_s
            for c in (self._totals, v.counters):
                c.map_changes += 1

    def _apply_waiting_maps(self, now_s: float) -> None:
        """Maps held back by the interval are used once it has passed, even if no frame follows."""
        with self._lock:
            waiting = [v for v in self._vehicles.values() if v.waiting_map is not None]
        for v in waiting:
            self._apply_waiting_map(v, now_s)

    def _ask_for_map(self, v: VehicleRecord) -> None:
        """Query ``<prefix>/<vehicle>/map`` (non-blocking); a reply arrives like a map sample."""
        now_s = time.monotonic()
        if now_s - v.map_query_s < self.config.map_query_interval_s:
            return
        v.map_query_s = now_s
        self._request_map(v.name)

    def _request_map(self, vehicle: str) -> None:
        """Send the map query of ``vehicle`` (the transport's; a worker process asks its parent)."""
        self._session.get(
            vehicle_key(self.config.prefix, vehicle, MAP),
            lambda reply: None if reply.ok is None else self._on_sample(reply.ok, MAP),
            timeout=self.config.map_query_interval_s,
        )
