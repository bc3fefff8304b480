"""Tiny synthetic labelled logs for the training tests (hand-made tracks, one straight road)."""

from pathlib import Path

import numpy as np

from graphsim.runtime.io.mcap_log import LogWriter
from graphsim.runtime.proto import pb
from tests.runtime.helpers import frame, obj, straight_lane_map

PERIOD_NS = 100_000_000
START_NS = 1_000_000_000


def write_log(path: Path, rng: np.random.Generator, num_pedestrians: int, num_frames: int = 50) -> None:
    """One log: the ego drives east along y = 0; pedestrians either cross the road or walk beside it.

    A crossing pedestrian walks south from y = 6 and enters the road (|y| < 1.75) at its event
    frame; the others walk east along y = 5 and leave the front view at theirs.
    """
    peds = []
    for k in range(num_pedestrians):
        crossing = bool(k % 3 == 0)
        event = int(rng.integers(32, num_frames - 2))
        x0 = float(rng.uniform(-20, 40))
        speed = float(rng.uniform(0.8, 1.6))
        peds.append((f"p{k}", crossing, event, x0, speed))
    labels = pb.CrossingLabels()
    with LogWriter(path) as w:
        w.write_map(straight_lane_map(), START_NS)
        for f in range(num_frames):
            t_s = f * 0.1
            objects = [obj("car", pb.VEHICLE, 30.0 - 6.0 * t_s, -1.0, yaw=np.pi, length=4.2, width=1.8)]
            for tid, crossing, event, x0, speed in peds:
                if crossing:
                    y = 1.75 + speed * (event - f) * 0.1
                    objects.append(obj(tid, pb.PEDESTRIAN, x0, y, yaw=-np.pi / 2))
                else:
                    objects.append(obj(tid, pb.PEDESTRIAN, x0 + speed * t_s, 5.0, yaw=0.0))
            w.write_tracks(frame(START_NS + f * PERIOD_NS, (-40.0 + 8.0 * t_s, 0.0), objects))
        for tid, crossing, event, _, _ in peds:
            event_ns = START_NS + event * PERIOD_NS
            labels.pedestrians.append(
                pb.PedestrianLabel(
                    track_id=tid,
                    crossing=crossing,
                    crossing_start_ns=event_ns if crossing else 0,
                    front_view_start_ns=START_NS,
                    front_view_end_ns=event_ns,
                )
            )
        w.write_labels(labels, START_NS)


def write_dataset(data_dir: Path, num_logs: int = 3, num_pedestrians: int = 6, seed: int = 0) -> Path:
    """``num_logs`` synthetic logs in ``data_dir``; returns it."""
    rng = np.random.default_rng(seed)
    data_dir.mkdir(parents=True, exist_ok=True)
    for i in range(num_logs):
        write_log(data_dir / f"log{i:02d}.mcap", rng, num_pedestrians)
    return data_dir
