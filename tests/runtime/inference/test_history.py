import dataclasses

import numpy as np
import pytest

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.inference import history as history_module
from graphsim.runtime.inference.history import HistoryRules, TrackHistory, resample_window
from graphsim.runtime.preprocessing.tracks import frame_from_proto, window_from_frames
from graphsim.runtime.proto import pb
from tests.runtime.helpers import frame, obj

PERIOD_NS = 100_000_000
RULES = HistoryRules(
    window_frames=5,
    period_ns=PERIOD_NS,
    max_gap_ns=5 * PERIOD_NS,
    tolerance_ns=PERIOD_NS // 10,
    idle_ns=2_000_000_000,
    max_tracks=4096,
    max_frames=128,
)


def random_frames(seed, count, period_ns=PERIOD_NS, ids=30, keep=0.8):
    """Frames with tracks that come and go for up to 2 frames (no restart at >= 6 Hz), categories mixed."""
    rng = np.random.default_rng(seed)
    absent = np.zeros(ids, dtype=int)
    out = []
    for k in range(count):
        shown = (rng.random(ids) < keep) | (absent == 2)
        absent = np.where(shown, 0, absent + 1)
        objects = [
            obj(f"t{i}", pb.PEDESTRIAN if i % 3 else pb.VEHICLE, *rng.normal(0.0, 10.0, 2), yaw=rng.uniform(-3, 3))
            for i in np.flatnonzero(shown).tolist()
        ]
        out.append(frame_from_proto(frame(1_000_000_000 + k * period_ns, tuple(rng.normal(0.0, 1.0, 2)), objects)))
    return out


def as_tracks(window):
    """``{track id: (category, present, xy, yaw, size)}`` of the tracks present in the window."""
    return {
        tid: (
            int(window.category[u]),
            window.present[:, u].tobytes(),
            window.xy_m[:, u].tobytes(),
            window.yaw_rad[:, u].tobytes(),
            window.size_m[:, u].tobytes(),
        )
        for u, tid in enumerate(window.track_ids)
    }


def reference_window(frames, grid_ns):
    """resample_window over every buffered frame, aligned by track id (no restarts in the input)."""
    aligned = window_from_frames(frames)
    a = aligned
    present, xy, yaw, size = resample_window(
        a.timestamps_ns, a.present, a.xy_m, a.yaw_rad, a.size_m, grid_ns, RULES.tolerance_ns
    )
    return {
        tid: (
            int(aligned.category[u]),
            present[:, u].tobytes(),
            xy[:, u].tobytes(),
            yaw[:, u].tobytes(),
            size[:, u].tobytes(),
        )
        for u, tid in enumerate(aligned.track_ids)
        if present[:, u].any() or u == 0
    }


@pytest.mark.parametrize("period_ns", [PERIOD_NS, PERIOD_NS // 2, 130_000_000], ids=["10hz-grid", "20hz", "7.7hz"])
def test_grid_window_equals_resampling_every_buffered_frame(period_ns):
    """The on-grid shortcut and the slot storage change nothing against plain resampling."""
    frames = random_frames(seed=1, count=30, period_ns=period_ns, keep=0.9)
    history = TrackHistory(RULES)
    gap_ns = RULES.max_gap_ns
    for k, f in enumerate(frames):
        slots = history.commit(f)
        window, targets = history.grid_window(f, slots)
        grid_ns = window.timestamps_ns
        assert grid_ns[-1] == f.timestamp_ns and (np.diff(grid_ns) == PERIOD_NS).all()
        assert window.track_ids[0] == "ego"
        # Every frame a gap may bridge into the grid, and one before it.
        horizon = grid_ns[0] - gap_ns
        first = max([i for i in range(k + 1) if frames[i].timestamp_ns <= horizon] or [0])
        assert as_tracks(window) == reference_window(frames[first : k + 1], grid_ns)
        full = window.present.all(axis=0)
        want = [
            tid
            for tid, cat in zip(f.track_ids[1:], f.category[1:].tolist(), strict=True)
            if cat == pb.PEDESTRIAN and full[window.track_ids.index(tid)]
        ]
        assert targets == (want if full[0] else [])


def test_results_do_not_depend_on_the_initial_capacities(monkeypatch):
    """Slot and row arrays grow (and rows compact) without changing a window."""
    frames = random_frames(seed=2, count=60, period_ns=PERIOD_NS // 4, ids=90)
    default = TrackHistory(RULES)
    monkeypatch.setattr(history_module, "_INITIAL_SLOTS", 1)
    monkeypatch.setattr(history_module, "_INITIAL_ROWS", 2)
    tiny = TrackHistory(RULES)
    for f in frames:
        a, b = default.grid_window(f, default.commit(f)), tiny.grid_window(f, tiny.commit(f))
        assert a[1] == b[1]
        assert a[0].track_ids == b[0].track_ids
        for name in ("category", "present", "xy_m", "yaw_rad", "size_m"):
            np.testing.assert_array_equal(getattr(a[0], name), getattr(b[0], name))
    assert default.num_tracks == tiny.num_tracks == 91


def test_a_restarted_track_forgets_its_old_segment_and_moves_last():
    def at(k, ids):
        objects = [obj(tid, pb.PEDESTRIAN, float(k), float(i)) for i, tid in enumerate(ids)]
        return frame_from_proto(frame(k * PERIOD_NS, (0.0, 0.0), objects))

    history = TrackHistory(RULES)
    for k in range(5):
        history.commit(at(k, ["a", "b"]))
    for k in range(5, 12):
        history.commit(at(k, ["b"]))
    # "a" was unseen for 0.8 s > max_gap: a new segment, ordered after "b", with one observation.
    f = at(12, ["a", "b"])
    window, targets = history.grid_window(f, history.commit(f))
    assert window.track_ids == ("ego", "b", "a")
    np.testing.assert_array_equal(window.present[:, 2], [False] * 4 + [True])
    assert targets == ["b"]


def test_the_track_cap_drops_the_least_recently_seen_first():
    rules = dataclasses.replace(RULES, max_tracks=3)
    history = TrackHistory(rules)
    history.commit(frame_from_proto(frame(0, (0.0, 0.0), [obj("a", pb.VEHICLE, 0, 0), obj("b", pb.VEHICLE, 1, 0)])))
    history.commit(frame_from_proto(frame(PERIOD_NS, (0.0, 0.0), [obj("b", pb.VEHICLE, 1, 0)])))
    f = frame_from_proto(frame(2 * PERIOD_NS, (0.0, 0.0), [obj("c", pb.VEHICLE, 2, 0)]))
    window, _ = history.grid_window(f, history.commit(f))
    assert history.num_tracks == 3
    assert window.track_ids == ("ego", "b", "c")  # "a", seen least recently, made room


def test_history_rules_are_validated():
    with pytest.raises(GraphsimInputError, match="max_frames >= 2"):
        dataclasses.replace(RULES, max_frames=1)
    with pytest.raises(GraphsimInputError, match="tolerance_ns >= 0"):
        dataclasses.replace(RULES, tolerance_ns=-1)
