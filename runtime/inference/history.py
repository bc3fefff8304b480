"""One vehicle's recent track history as preallocated arrays, and its resampling onto the model grid.

:class:`TrackHistory` holds the frames of the last second or so in dense ``(frame row, track slot)``
arrays: every live track segment owns a slot (a column) for as long as it lives, every buffered
frame a row, so committing a frame is a handful of vectorised writes and a grid window is a slice
of the rows gathered on the slots. When the buffered frame times already are the grid times (10 Hz
input, the common case) a track observed at every grid time is copied as is; only the others go
through :func:`resample_window` (whose result for an exactly observed grid time is that observation,
bit for bit, so the shortcut changes nothing). The rules themselves are described in
:mod:`graphsim.runtime.inference.predictor`.

Values where ``present`` is False are left over from older frames (finite, never read into a
window): a grid window copies only tracks observed at every grid time, and
:func:`resample_window` reads an absent cell only where its output is absent, and zeroes those.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.tracks import Category, Frame, Window

_INITIAL_SLOTS = 64
_INITIAL_ROWS = 16
_NEVER_NS = np.iinfo(np.int64).max


@dataclass(frozen=True)
class HistoryRules:
    """The history bounds of :class:`TrackHistory`, in ns (see ``StateConfig``).

    Attributes:
        window_frames: T, grid frames per window.
        period_ns: Grid period, ns.
        max_gap_ns: A longer gap between two observations of a track restarts it.
        tolerance_ns: How far a grid time may lie outside a track's observations and still hold the nearest.
        idle_ns: A track unseen for longer is forgotten.
        max_tracks: At most this many tracks are held; beyond it the least recently seen go.
        max_frames: At most this many frames are buffered.
    """

    window_frames: int
    period_ns: int
    max_gap_ns: int
    tolerance_ns: int
    idle_ns: int
    max_tracks: int
    max_frames: int

    def __post_init__(self) -> None:
        positive = ("window_frames", "period_ns", "max_gap_ns", "idle_ns", "max_tracks")
        bad = [name for name in positive if getattr(self, name) < 1]
        if bad or self.tolerance_ns < 0 or self.max_frames < 2:
            raise GraphsimInputError(
                f"history rules need {', '.join(positive)} >= 1, tolerance_ns >= 0 and max_frames >= 2: {self}"
            )


class TrackHistory:
    """The buffered frames of one vehicle on per-track slots.

    Args:
        rules: Bounds and gap rules.
    """

    def __init__(self, rules: HistoryRules) -> None:
        self.rules = rules
        self._grid_offsets_ns = np.arange(rules.window_frames - 1, -1, -1, dtype=np.int64) * rules.period_ns
        self._alloc_slots(_INITIAL_SLOTS)
        self._alloc_rows(_INITIAL_ROWS)
        self.clear()

    # --- storage ------------------------------------------------------------------------------

    def _alloc_slots(self, capacity: int) -> None:
        """(Re)allocate the per-slot arrays (empty history)."""
        self._slot_capacity = capacity
        self._last_ns = np.full(capacity, _NEVER_NS, dtype=np.int64)  # free slots never go idle
        self._segment = np.zeros(capacity, dtype=np.int64)  # segment creation order: window column order
        self._inserted = np.zeros(capacity, dtype=np.int64)  # track creation order: ties of the cap eviction
        self._category = np.zeros(capacity, dtype=np.int8)  # latest observed category
        self._live = np.zeros(capacity, dtype=bool)
        self._slot_id: list[str | None] = [None] * capacity

    def _alloc_rows(self, capacity: int) -> None:
        """(Re)allocate the frame arrays for ``capacity`` rows on the current slot capacity (zeroed)."""
        s = self._slot_capacity
        self._row_capacity = capacity
        self._times_ns = np.zeros(capacity, dtype=np.int64)
        self._present = np.zeros((capacity, s), dtype=bool)
        self._xy_m = np.zeros((capacity, s, 2))
        self._yaw_rad = np.zeros((capacity, s))
        self._size_m = np.zeros((capacity, s, 2))

    def clear(self) -> None:
        """Forget every track and frame (the arrays are kept)."""
        self._slot_of: dict[str, int] = {}
        self._free = list(range(self._slot_capacity - 1, -1, -1))
        self._live[:] = False
        self._last_ns[:] = _NEVER_NS
        self._slot_id = [None] * self._slot_capacity
        self._present[:] = False
        self._start = 0
        self._count = 0
        self._next_segment = 0
        self._next_inserted = 0
        self._order: np.ndarray | None = None  # window column order of the slots, ego first (cached)
        self._order_ids: tuple[str, ...] = ()
        self.ego_id: str | None = None

    def _slot_arrays(self) -> tuple[np.ndarray, ...]:
        return (self._last_ns, self._segment, self._inserted, self._category, self._live)

    def _row_arrays(self) -> tuple[np.ndarray, ...]:
        return (self._times_ns, self._present, self._xy_m, self._yaw_rad, self._size_m)

    def _grow_slots(self) -> None:
        """Double the slot capacity, keeping every slot's data."""
        old = self._slot_capacity
        slot_arrays, row_arrays, ids = self._slot_arrays(), self._row_arrays(), self._slot_id
        self._alloc_slots(2 * old)
        self._alloc_rows(self._row_capacity)
        for dst, src in zip(self._slot_arrays(), slot_arrays, strict=True):
            dst[:old] = src
        self._times_ns[:] = row_arrays[0]
        for dst, src in zip(self._row_arrays()[1:], row_arrays[1:], strict=True):
            dst[:, :old] = src
        self._slot_id = ids + [None] * old
        self._free.extend(range(2 * old - 1, old - 1, -1))

    def _append_row(self) -> int:
        """Index of an empty row after the buffered ones, compacting or growing the row arrays."""
        end = self._start + self._count
        if end == self._row_capacity:
            kept = tuple(a[self._start : end].copy() for a in self._row_arrays())
            if 2 * self._count > self._row_capacity:
                self._alloc_rows(2 * self._row_capacity)
            for dst, src in zip(self._row_arrays(), kept, strict=True):
                dst[: self._count] = src
            self._start, end = 0, self._count
        self._present[end] = False
        return end

    def _clear_slots(self, slots: list[int]) -> None:
        """Forget the buffered observations of ``slots`` (a dead or restarted segment)."""
        self._present[:, slots] = False

    # --- public API ---------------------------------------------------------------------------

    @property
    def num_tracks(self) -> int:
        """Tracks currently held (ego included)."""
        return len(self._slot_of)

    @property
    def num_frames(self) -> int:
        """Frames currently buffered."""
        return self._count

    def commit(self, frame: Frame) -> np.ndarray:
        """Add an accepted frame (later than every buffered one, same ego id).

        A track unseen for longer than ``max_gap_ns`` starts a new segment (its buffered
        observations are forgotten); tracks idle for longer than ``idle_ns`` are dropped, and the
        least recently seen beyond ``max_tracks``.

        Returns:
            (N,) int64 slot of each row of ``frame``.
        """
        rules = self.rules
        t = frame.timestamp_ns
        slot_of = self._slot_of
        listed = [slot_of.get(tid, -1) for tid in frame.track_ids]
        slots = np.array(listed, dtype=np.int64)
        # Usually every track is known and none restarts: two numpy calls decide it.
        if -1 in listed or self._last_ns[slots].min() < t - rules.max_gap_ns:
            known = slots >= 0
            restarted = known & (t - self._last_ns[slots] > rules.max_gap_ns)
            self._start_segments(frame, slots, np.flatnonzero(~known | restarted), known)
        self._last_ns[slots] = t
        self._category[slots] = frame.category
        self._evict(t)
        row = self._append_row()
        self._times_ns[row] = t
        self._present[row, slots] = True
        self._xy_m[row, slots] = frame.xy_m
        self._yaw_rad[row, slots] = frame.yaw_rad
        self._size_m[row, slots] = frame.size_m
        self._count += 1
        self._prune(t)
        self.ego_id = frame.track_ids[0]
        return slots

    def _start_segments(self, frame: Frame, slots: np.ndarray, rows: np.ndarray, known: np.ndarray) -> None:
        """New segments, in row order, for the new tracks and the restarted ones among ``rows``."""
        restarted = []
        for row in rows.tolist():
            if known[row]:
                slot = int(slots[row])
                restarted.append(slot)
            else:
                if not self._free:
                    self._grow_slots()
                slot = self._free.pop()
                tid = frame.track_ids[row]
                self._slot_of[tid] = slot
                self._slot_id[slot] = tid
                self._live[slot] = True
                self._inserted[slot] = self._next_inserted
                self._next_inserted += 1
                slots[row] = slot
            self._segment[slot] = self._next_segment
            self._next_segment += 1
        if restarted:
            self._clear_slots(restarted)
        self._order = None

    def _evict(self, t: int) -> None:
        """Drop idle tracks, and the least recently seen beyond ``max_tracks``."""
        over = len(self._slot_of) - self.rules.max_tracks
        if over <= 0 and self._last_ns.min() >= t - self.rules.idle_ns:
            return
        stale = self._last_ns < t - self.rules.idle_ns
        if over > int(np.count_nonzero(stale)):
            held = np.flatnonzero(self._live)
            # Least recently seen first; ties in track creation order.
            drop = held[np.lexsort((self._inserted[held], self._last_ns[held]))[:over]].tolist()
        else:
            drop = np.flatnonzero(stale).tolist()
        for slot in drop:
            del self._slot_of[self._slot_id[slot]]
            self._slot_id[slot] = None
            self._live[slot] = False
            self._free.append(slot)
        self._last_ns[drop] = _NEVER_NS
        self._clear_slots(drop)
        self._order = None

    def _prune(self, t: int) -> None:
        """Keep one frame before the earliest grid time a gap may bridge, nothing older."""
        rules = self.rules
        horizon = t - (rules.window_frames - 1) * rules.period_ns - rules.max_gap_ns
        times = self._times_ns
        drop = 0
        while self._count - drop > 2 and times[self._start + drop + 1] <= horizon:
            drop += 1
        drop = max(drop, self._count - rules.max_frames)
        self._start += drop
        self._count -= drop

    def _window_order(self, ego_slot: int) -> tuple[np.ndarray, tuple[str, ...]]:
        """Slots of the live tracks in window column order (ego first, then by segment) and their ids."""
        if self._order is None or self._order[0] != ego_slot:
            held = np.flatnonzero(self._live)
            others = held[held != ego_slot]
            others = others[np.argsort(self._segment[others], kind="stable")]
            self._order = np.concatenate([np.array([ego_slot], dtype=np.int64), others])
            ids = self._slot_id
            self._order_ids = tuple(ids[s] for s in self._order.tolist())
        return self._order, self._order_ids

    def grid_window(self, frame: Frame, slots: np.ndarray) -> tuple[Window, list[str]]:
        """The buffered frames resampled onto the model grid ending at ``frame`` (the latest commit).

        Args:
            frame: The frame just committed.
            slots: Its rows' slots, as :meth:`commit` returned them.

        Returns:
            The T-frame window (live tracks present at some grid time; ego first, then in segment
            order) and the pedestrians present at every grid time (in ``frame``'s row order; none
            unless the ego is).
        """
        t_frames = self.rules.window_frames
        grid_ns = frame.timestamp_ns - self._grid_offsets_ns
        order, order_ids = self._window_order(int(slots[0]))
        start, end = self._start, self._start + self._count
        if self._count >= t_frames and np.array_equal(self._times_ns[end - t_frames : end], grid_ns):
            rows = slice(end - t_frames, end)
            present = self._present[rows][:, order]
            xy = self._xy_m[rows][:, order]
            yaw = self._yaw_rad[rows][:, order]
            size = self._size_m[rows][:, order]
            full = present.all(axis=0)
            if not full.all():
                # Only tracks missing at a grid time need the brackets of resample_window.
                need = np.flatnonzero(~full)
                present[:, need], xy[:, need], yaw[:, need], size[:, need] = self._resample(
                    order[need], slice(start, end), grid_ns
                )
                full = present.all(axis=0)
        else:
            present, xy, yaw, size = self._resample(order, slice(start, end), grid_ns)
            full = present.all(axis=0)
        category = self._category[order]
        keep = present.any(axis=0)
        keep[0] = True
        track_ids = order_ids
        if not keep.all():
            # Tracks absent from the whole grid would only cost preprocessing time.
            present, xy, yaw, size = present[:, keep], xy[:, keep], yaw[:, keep], size[:, keep]
            category = category[keep]
            track_ids = tuple(tid for tid, k in zip(order_ids, keep.tolist(), strict=True) if k)
        window = Window(
            timestamps_ns=grid_ns,
            track_ids=track_ids,
            category=category,
            present=present,
            xy_m=xy,
            yaw_rad=yaw,
            size_m=size,
        )
        if not full[0]:
            return window, []
        column = np.empty(self._slot_capacity, dtype=np.int64)
        column[order] = np.arange(order.size)
        target = (frame.category[1:] == Category.PEDESTRIAN) & full[column[slots[1:]]]
        ids = frame.track_ids
        return window, [ids[row] for row in (np.flatnonzero(target) + 1).tolist()]

    def _resample(
        self, slots: np.ndarray, rows: slice, grid_ns: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`resample_window` of the buffered ``rows`` on ``slots``."""
        return resample_window(
            self._times_ns[rows],
            self._present[rows][:, slots],
            self._xy_m[rows][:, slots],
            self._yaw_rad[rows][:, slots],
            self._size_m[rows][:, slots],
            grid_ns,
            self.rules.tolerance_ns,
        )


def resample_window(
    timestamps_ns: np.ndarray,
    present: np.ndarray,
    xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    size_m: np.ndarray,
    grid_ns: np.ndarray,
    tolerance_ns: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Resample aligned track arrays onto grid times (rules in :mod:`graphsim.runtime.inference.predictor`).

    Every column is resampled on its own (a subset of columns gives the same values).

    Args:
        timestamps_ns: (F,) strictly increasing observation frame times, ns.
        present: (F, U) bool, track u observed in frame f (and within its current segment).
        xy_m: (F, U, 2) positions, m.
        yaw_rad: (F, U) headings, rad.
        size_m: (F, U, 2) [length, width], m.
        grid_ns: (T,) increasing grid times, ns.
        tolerance_ns: Hold the first / last observation this far outside a track's span.

    Returns:
        present (T, U) bool, xy_m (T, U, 2), yaw_rad (T, U), size_m (T, U, 2); 0 where absent.
    """
    f, u = present.shape
    idx = np.arange(f)[:, None]
    # prev[f, u]: last observed frame <= f (-1 none); nxt[f, u]: first observed frame >= f (f none).
    prev = np.maximum.accumulate(np.where(present, idx, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(present, idx, f)[::-1], axis=0)[::-1]
    # Frame at or before each grid time, and the one after it.
    at = np.searchsorted(timestamps_ns, grid_ns, side="right") - 1  # (T,)
    cols = np.arange(u)[None, :]
    before = np.where(at[:, None] >= 0, prev[np.clip(at, 0, f - 1)], -1)  # (T, U)
    after_row = np.clip(at + 1, 0, f - 1)
    after = np.where((at[:, None] + 1) < f, nxt[after_row], f)
    # An observation exactly at the grid time is its own bracket.
    exact = (before >= 0) & (timestamps_ns[np.clip(before, 0, f - 1)] == grid_ns[:, None])
    after = np.where(exact, before, after)
    has_b = before >= 0
    has_a = after < f
    tb = timestamps_ns[np.clip(before, 0, f - 1)]
    ta = timestamps_ns[np.clip(after, 0, f - 1)]
    g = grid_ns[:, None]
    both = has_b & has_a
    hold_b = has_b & ~has_a & (g - tb <= tolerance_ns)
    hold_a = has_a & ~has_b & (ta - g <= tolerance_ns)
    out_present = both | hold_b | hold_a
    b = np.clip(before, 0, f - 1)
    a = np.where(has_a, np.clip(after, 0, f - 1), b)
    b = np.where(has_b, b, a)
    span = (ta - tb).astype(np.float64)
    w = np.where(both & (span > 0), (g - tb) / np.where(span > 0, span, 1.0), 0.0)
    w = np.where(hold_a, 1.0, w)
    xy = xy_m[b, cols] * (1.0 - w)[..., None] + xy_m[a, cols] * w[..., None]
    near = np.where(w > 0.5, a, b)
    yaw = yaw_rad[near, cols]
    size = size_m[near, cols]
    xy[~out_present] = 0.0
    yaw = np.where(out_present, yaw, 0.0)
    size[~out_present] = 0.0
    return out_present, xy, yaw, size
