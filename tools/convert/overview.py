"""Bird's-eye PNG of a converted log: ``python -m graphsim.tools.convert.overview LOG.mcap --out PNG``.

Draws the lane map (drivable areas, crosswalks, centrelines), the ego's trajectory and every
pedestrian track coloured by its label (red: crossing, with the crossing span bold; blue:
labelled not crossing; grey: never in the ego's front view), to check a conversion by eye.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graphsim.runtime.errors import GraphsimInputError, require_extra
from graphsim.runtime.logio import iter_tracks, read_labels, read_map
from graphsim.runtime.proto import pb


def plot_log(log_path: Path, out_path: Path) -> None:
    """Render ``log_path`` to ``out_path``."""
    require_extra("matplotlib", "train")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lane_map = read_map(log_path)
    labels = read_labels(log_path)
    if lane_map is None or labels is None:
        raise GraphsimInputError(f"{log_path}: needs a /graphsim/map and a /graphsim/labels message")
    ego: list[tuple[float, float]] = []
    peds: dict[str, list[tuple[int, float, float]]] = defaultdict(list)
    for frame in iter_tracks(log_path):
        ego.append((frame.ego.x, frame.ego.y))
        for obj in frame.objects:
            if obj.category == pb.PEDESTRIAN:
                peds[obj.track_id].append((frame.timestamp_ns, obj.x, obj.y))
    fig, ax = plt.subplots(figsize=(10, 10))
    for poly in lane_map.drivable_areas:
        ax.fill([p.x for p in poly.points], [p.y for p in poly.points], color="0.9", zorder=0)
    for poly in lane_map.crosswalks:
        ax.fill([p.x for p in poly.points], [p.y for p in poly.points], color="khaki", zorder=1)
    for lane in lane_map.lanes:
        ax.plot([p.x for p in lane.centerline], [p.y for p in lane.centerline], color="0.7", lw=0.5, zorder=2)
    by_id = {label.track_id: label for label in labels.pedestrians}
    for track_id, rows in peds.items():
        t, x, y = (np.array(v) for v in zip(*rows, strict=True))
        label = by_id.get(track_id)
        color = "0.6" if label is None else ("red" if label.crossing else "tab:blue")
        ax.plot(x, y, color=color, lw=1.0, zorder=3)
        if label is not None and label.crossing:
            end = label.crossing_end_ns or t[-1]
            span = (t >= label.crossing_start_ns) & (t <= end)
            ax.plot(x[span], y[span], color="red", lw=3.0, zorder=4)
    e = np.array(ego)
    ax.plot(e[:, 0], e[:, 1], color="black", lw=2.0, zorder=5, label="ego")
    ax.annotate("start", e[0], zorder=6)
    crossing = sum(label.crossing for label in labels.pedestrians)
    ax.set_title(
        f"{log_path.name}: {len(peds)} pedestrians, {len(labels.pedestrians)} labelled, {crossing} crossing (red)"
    )
    ax.set_aspect("equal")
    ax.set_xlabel(f"x [m] ({lane_map.frame_id})")
    ax.set_ylabel("y [m]")
    pad = 30.0
    ax.set_xlim(e[:, 0].min() - 2 * pad, e[:, 0].max() + 2 * pad)
    ax.set_ylim(e[:, 1].min() - 2 * pad, e[:, 1].max() + 2 * pad)
    fig.tight_layout()
    fig.savefig(out_path, dpi=120)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.convert.overview", description=__doc__)
    parser.add_argument("log", type=Path, help="a converted .mcap log")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    plot_log(args.log, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
