"""The benchmark's crossing label, accumulated frame by frame from SUMO ground truth.

A pedestrian is labelled *crossing* (for one ego) when it steps onto a carriageway lane or a
pedestrian crossing that lies on the ego's route 0–50 m ahead of the ego's front bumper while
the pedestrian is in the ego's front view (within ±60° of its heading and 50 m of its box
centre). ``crossing_start_ns`` is the first such frame; ``crossing_end_ns`` the last frame of
that stay on the carriageway (the frame it leaves it). The front-view span runs from the first
to the last frame inside the sector. Only pedestrians that enter the front view get a label;
the others have no event under the window protocol. Positions are ground truth (perception
noise does not move labels). The front-view sector test is shared with the converters' derived
labels (:func:`graphsim.tools.dataset.labeling.in_front_view`).
"""

from __future__ import annotations

from dataclasses import dataclass

from graphsim.runtime.proto import pb


@dataclass
class _PedState:
    front_view_start_ns: int = 0
    front_view_end_ns: int = 0
    crossing_start_ns: int = 0
    crossing_end_ns: int = 0
    crossing_open: bool = False


class CrossingLabeler:
    """Accumulates one ego's labels; memory is one small record per pedestrian seen."""

    def __init__(self) -> None:
        self._peds: dict[str, _PedState] = {}

    def update(
        self, timestamp_ns: int, track_id: str, front_view: bool, on_carriageway: bool, on_route_ahead: bool
    ) -> None:
        """Feed one frame of one pedestrian.

        Args:
            timestamp_ns: Frame time (> 0), ns.
            track_id: The pedestrian.
            front_view: Inside the ego's front view this frame.
            on_carriageway: On a carriageway lane or a crossing this frame.
            on_route_ahead: That lane or crossing lies on the ego's route 0–50 m ahead.
        """
        s = self._peds.get(track_id)
        if s is None:
            s = self._peds[track_id] = _PedState()
        if front_view:
            if s.front_view_start_ns == 0:
                s.front_view_start_ns = timestamp_ns
            s.front_view_end_ns = timestamp_ns
        if s.crossing_start_ns == 0:
            if front_view and on_carriageway and on_route_ahead:
                s.crossing_start_ns = s.crossing_end_ns = timestamp_ns
                s.crossing_open = True
        elif s.crossing_open:
            if on_carriageway:
                s.crossing_end_ns = timestamp_ns
            else:
                s.crossing_open = False

    def labels(self) -> pb.CrossingLabels:
        """Labels of every pedestrian that entered the front view, sorted by track id."""
        out = pb.CrossingLabels()
        for tid in sorted(self._peds):
            s = self._peds[tid]
            if s.front_view_start_ns == 0:
                continue
            out.pedestrians.append(
                pb.PedestrianLabel(
                    track_id=tid,
                    crossing=s.crossing_start_ns != 0,
                    crossing_start_ns=s.crossing_start_ns,
                    crossing_end_ns=s.crossing_end_ns,
                    front_view_start_ns=s.front_view_start_ns,
                    front_view_end_ns=s.front_view_end_ns,
                    derived=True,
                )
            )
        return out
