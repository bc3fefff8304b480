import numpy as np
import pytest

from graphsim.runtime.preprocessing.protocol import ProtocolConfig, sample_windows
from graphsim.runtime.proto import pb

FRAMES = np.arange(60, dtype=np.int64) * 100_000_000


def test_windows_end_one_to_two_seconds_before_the_crossing():
    label = pb.PedestrianLabel(track_id="p", crossing=True, crossing_start_ns=int(FRAMES[40]))
    windows = sample_windows(FRAMES, np.ones(60, bool), label)
    assert [w.end_index for w in windows] == [20, 22, 24, 26, 28, 30]
    assert [w.tte_frames for w in windows] == [20, 18, 16, 14, 12, 10]
    assert all(w.crossing for w in windows)


def test_non_crossing_event_is_the_last_front_view_frame():
    label = pb.PedestrianLabel(track_id="p", crossing=False, front_view_end_ns=int(FRAMES[25]))
    windows = sample_windows(FRAMES, np.ones(60, bool), label)
    assert [w.end_index for w in windows] == [5, 7, 9, 11, 13, 15]
    assert not any(w.crossing for w in windows)


def test_windows_need_the_pedestrian_in_every_frame():
    present = np.ones(60, bool)
    present[23] = False
    label = pb.PedestrianLabel(track_id="p", crossing=True, crossing_start_ns=int(FRAMES[40]))
    ends = [w.end_index for w in sample_windows(FRAMES, present, label)]
    assert ends == [20, 22, 28, 30]  # the windows ending at 24 and 26 contain frame 23


@pytest.mark.parametrize(
    "label",
    [
        pb.PedestrianLabel(track_id="p", crossing=False),
        pb.PedestrianLabel(track_id="p", crossing=True),
        pb.PedestrianLabel(track_id="p", crossing=True, crossing_start_ns=int(FRAMES[12])),
    ],
    ids=["never-in-front-view", "crossing-start-unseen", "event-too-early"],
)
def test_no_windows_without_a_usable_event(label):
    assert sample_windows(FRAMES, np.ones(60, bool), label) == []


def test_step_follows_the_benchmark_formula():
    assert ProtocolConfig().step_frames == 2
    assert ProtocolConfig(overlap=0.0).step_frames == 5
    assert ProtocolConfig(window_frames=16, overlap=0.6).step_frames == 6
