"""A bird's-eye PNG of one labelled log: lane map, ego path, pedestrian tracks coloured by label.

For eyeballing a simulated scene (``graphsim sim --plot``) or a conversion
(``python -m graphsim.tools.logplot LOG.mcap --out PNG``); needs matplotlib (extra ``train``).
Crossing pedestrians are red with their crossing span bold, the others blue, pedestrians never
in the ego's front view pale.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.io.mcap_log import iter_tracks, read_labels, read_map
from graphsim.runtime.proto import pb

Path2 = list[tuple[float, float]]


def _tracks(path: Path) -> tuple[np.ndarray, dict[str, Path2], dict[str, Path2], dict[str, list[int]]]:
    """Ego path (F, 2), per-track paths of pedestrians and of other road users (m), pedestrian times (ns).

    A track's path has a (nan, nan) break wherever it was not observed, so gaps are not drawn
    as jumps; a pedestrian's times hold -1 at those breaks.
    """
    ego: Path2 = []
    peds: dict[str, Path2] = {}
    ped_ns: dict[str, list[int]] = {}
    others: dict[str, Path2] = {}
    last_seen: dict[str, int] = {}
    for index, frame in enumerate(iter_tracks(path)):
        ego.append((frame.ego.x, frame.ego.y))
        for obj in frame.objects:
            is_ped = obj.category == pb.PEDESTRIAN
            track = (peds if is_ped else others).setdefault(obj.track_id, [])
            times = ped_ns.setdefault(obj.track_id, []) if is_ped else None
            if track and last_seen[obj.track_id] != index - 1:
                track.append((np.nan, np.nan))
                if times is not None:
                    times.append(-1)
            track.append((obj.x, obj.y))
            if times is not None:
                times.append(frame.timestamp_ns)
            last_seen[obj.track_id] = index
    return np.asarray(ego, dtype=np.float64).reshape(-1, 2), peds, others, ped_ns


def plot_log(path: str | Path, png: str | Path) -> Path:
    """Render ``path`` to ``png`` and return it.

    Raises:
        GraphsimInputError: The log has no map or no labels.
    """
    require_extra("matplotlib", "train")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path, png = Path(path), Path(png)
    lane_map, labels = read_map(path), read_labels(path)
    if lane_map is None or labels is None:
        raise GraphsimInputError(f"{path}: a plot needs the log's map and labels")
    ego, peds, others, ped_ns = _tracks(path)
    crossing = {p.track_id: p for p in labels.pedestrians if p.crossing}
    labelled = {p.track_id for p in labels.pedestrians}
    fig, ax = plt.subplots(figsize=(9, 9), dpi=110)
    for poly in lane_map.drivable_areas:
        xy = np.array([(p.x, p.y) for p in poly.points])
        ax.fill(xy[:, 0], xy[:, 1], color="0.9", zorder=0)
    for poly in lane_map.crosswalks:
        xy = np.array([(p.x, p.y) for p in poly.points])
        ax.fill(xy[:, 0], xy[:, 1], color="gold", alpha=0.7, zorder=1)
    for lane in lane_map.lanes:
        xy = np.array([(p.x, p.y) for p in lane.centerline])
        ax.plot(xy[:, 0], xy[:, 1], color="0.6", lw=0.6, zorder=1)
    for track in others.values():
        xy = np.asarray(track)
        ax.plot(xy[:, 0], xy[:, 1], color="0.35", lw=0.5, alpha=0.5, zorder=2)
    for tid, track in sorted(peds.items()):
        xy = np.asarray(track)
        if tid in crossing:
            style = {"color": "crimson", "lw": 1.6, "zorder": 4}
        elif tid in labelled:
            style = {"color": "royalblue", "lw": 1.0, "zorder": 3}
        else:
            style = {"color": "lightsteelblue", "lw": 0.6, "zorder": 2}
        ax.plot(xy[:, 0], xy[:, 1], **style)
        if tid in crossing:
            label = crossing[tid]
            t = np.asarray(ped_ns[tid])
            end_ns = label.crossing_end_ns or int(t.max())
            span = xy.copy()
            span[(t < label.crossing_start_ns) | (t > end_ns)] = np.nan
            ax.plot(span[:, 0], span[:, 1], color="crimson", lw=3.5, zorder=4)
    ax.plot(ego[:, 0], ego[:, 1], color="black", lw=2.2, zorder=5, label="ego")
    if len(ego):
        ax.annotate("", xy=ego[-1], xytext=ego[max(len(ego) - 15, 0)], arrowprops={"arrowstyle": "->", "lw": 2})
    ax.plot([], [], color="crimson", label=f"crossing ({len(crossing)})")
    ax.plot([], [], color="royalblue", label=f"not crossing ({len(labelled) - len(crossing)})")
    ax.plot([], [], color="lightsteelblue", label="never in front view")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"{path.name}: {len(ego)} frames, {len(peds)} pedestrians; yellow = exported crosswalks")
    ax.set_xlabel(f"x [m] ({lane_map.frame_id})")
    ax.set_ylabel("y [m]")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, bbox_inches="tight")
    plt.close(fig)
    return png


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m graphsim.tools.logplot LOG.mcap --out PNG``."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.logplot", description=__doc__)
    parser.add_argument("log", type=Path, help="a labelled .mcap log")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    plot_log(args.log, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
