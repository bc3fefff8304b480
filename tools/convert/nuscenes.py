"""nuScenes scene -> :class:`LogTracks` at 10 Hz, PePScenes-style.

Every object's 2 Hz keyframe boxes are interpolated to 10 Hz along its prev/next chain
(:mod:`interpolate`), the ego pose is interpolated at the same timestamps from the scene's
``ego_pose`` records (those its ``sample_data`` refer to), and nuScenes' [width, length,
height] sizes become graphsim's [length, width, height]. Timestamps are µs in nuScenes, ns here.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.tools.convert import quaternions
from graphsim.tools.convert.categories import NUSCENES_CATEGORIES, ClutterPolicy, map_category
from graphsim.tools.convert.ego import NUSCENES_EGO, EgoShape, ego_trajectory
from graphsim.tools.convert.interpolate import lerp_at, slerp_at, track_frames, upsample_timestamps
from graphsim.tools.convert.logdata import EgoTrajectory, LogTracks, TrackPart, stack_tracks
from graphsim.tools.convert.nuscenes_map import MapConfig
from graphsim.tools.convert.nuscenes_tables import NuScenesTables, Record, instance_chain, scene_samples

US_TO_NS = 1000


@dataclass(frozen=True)
class NuScenesConfig:
    """nuScenes conversion parameters.

    Attributes:
        upsample_factor: Frames per keyframe interval (5: 2 Hz keyframes -> 10 Hz, PePScenes).
        max_gap_samples: Largest keyframe distance between two annotations of an instance that
            is bridged by interpolation; across longer gaps the object is absent (1: only
            consecutive keyframes, nothing is invented across a missed annotation).
        ego_pose_tolerance_ms: How far a frame may lie outside the scene's ego poses (held
            at the nearest pose), ms.
        clutter: What static clutter (barriers, cones, debris, racks) becomes.
        ego: The ego vehicle's box.
        map: Map discretisation and cropping.
    """

    upsample_factor: int = 5
    max_gap_samples: int = 1
    ego_pose_tolerance_ms: float = 100.0
    clutter: ClutterPolicy = ClutterPolicy.OTHER
    ego: EgoShape = NUSCENES_EGO
    map: MapConfig = field(default_factory=MapConfig)

    def __post_init__(self) -> None:
        if self.upsample_factor < 1 or self.max_gap_samples < 1 or self.ego_pose_tolerance_ms < 0:
            raise GraphsimInputError(f"invalid nuScenes config {self}")


@dataclass(frozen=True)
class SceneIndex:
    """What belongs to each scene, built once per release.

    Attributes:
        ego_pose_tokens: scene token -> ego pose tokens of its sample_data.
        instance_tokens: scene token -> instance tokens annotated in it (sorted).
    """

    ego_pose_tokens: dict[str, list[str]]
    instance_tokens: dict[str, list[str]]


def vectors(records: list[Record], field: str, size: int, file: Path) -> np.ndarray:
    """(len(records), size) float64 of a numeric list field, checked per record.

    Raises:
        GraphsimInputError: A value that is not a list of ``size`` finite numbers (a rotation
            must also have non-zero norm), naming the file and record.
    """
    out = np.empty((len(records), size))
    for i, record in enumerate(records):
        value = record[field]
        try:
            row = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            row = np.empty(0)
        if row.shape != (size,) or not np.isfinite(row).all() or (field == "rotation" and not row.any()):
            raise GraphsimInputError(
                f"{file}: record '{record['token']}': field '{field}' must be {size} finite numbers, got {value!r}"
            )
        out[i] = row
    return out


def index_scenes(tables: NuScenesTables) -> SceneIndex:
    """Group ego poses and instances by scene."""
    samples = tables.tables["sample"]
    poses: dict[str, list[str]] = defaultdict(list)
    for sd in tables.tables["sample_data"].values():
        poses[samples[sd["sample_token"]]["scene_token"]].append(sd["ego_pose_token"])
    anns = tables.tables["sample_annotation"]
    instances: dict[str, set[str]] = defaultdict(set)
    for inst in tables.tables["instance"].values():
        first = anns[inst["first_annotation_token"]]
        instances[samples[first["sample_token"]]["scene_token"]].add(inst["token"])
    return SceneIndex(ego_pose_tokens=dict(poses), instance_tokens={k: sorted(v) for k, v in instances.items()})


def _ego(
    tables: NuScenesTables, scene: Record, index: SceneIndex, frame_ns: np.ndarray, config: NuScenesConfig
) -> EgoTrajectory:
    where = f"{tables.file('scene')}: scene '{scene['token']}' ({scene['name']})"
    tokens = index.ego_pose_tokens.get(scene["token"], [])
    if not tokens:
        raise GraphsimInputError(f"{where}: no sample_data / ego_pose records")
    by_time: dict[int, Record] = {}
    for token in tokens:
        pose = tables.tables["ego_pose"][token]
        by_time.setdefault(int(pose["timestamp"]) * US_TO_NS, pose)
    pose_ns = np.array(sorted(by_time), dtype=np.int64)
    records = [by_time[t] for t in pose_ns]
    translation = vectors(records, "translation", 3, tables.file("ego_pose"))
    rotation = quaternions.normalize(vectors(records, "rotation", 4, tables.file("ego_pose")))
    tol_ns = config.ego_pose_tolerance_ms * 1e6
    if frame_ns[0] < pose_ns[0] - tol_ns or frame_ns[-1] > pose_ns[-1] + tol_ns:
        raise GraphsimInputError(
            f"{where}: ego poses span {pose_ns[0]}..{pose_ns[-1]} ns, frames {frame_ns[0]}..{frame_ns[-1]} ns"
        )
    return ego_trajectory(
        frame_ns, lerp_at(pose_ns, translation, frame_ns), slerp_at(pose_ns, rotation, frame_ns), config.ego
    )


def scene_tracks(tables: NuScenesTables, scene: Record, index: SceneIndex, config: NuScenesConfig) -> LogTracks:
    """Convert one scene to 10 Hz tracks.

    Raises:
        GraphsimInputError: Broken sample / annotation chains, out-of-order timestamps,
            annotations outside the scene, unknown categories, missing ego poses.
    """
    samples = scene_samples(tables, scene)
    sample_pos = {s["token"]: i for i, s in enumerate(samples)}
    key_ns = np.array([s["timestamp"] for s in samples], dtype=np.int64) * US_TO_NS
    frame_ns = upsample_timestamps(key_ns, config.upsample_factor)
    ego = _ego(tables, scene, index, frame_ns, config)
    track_ids: list[str] = []
    categories: list[int] = []
    parts: list[TrackPart] = []
    for inst_token in index.instance_tokens.get(scene["token"], []):
        inst = tables.tables["instance"][inst_token]
        cat_name = tables.tables["category"][inst["category_token"]]["name"]
        category = map_category(
            NUSCENES_CATEGORIES,
            cat_name,
            config.clutter,
            f"{tables.file('category')}: record '{inst['category_token']}'",
        )
        chain = instance_chain(tables, inst)
        positions = []
        for ann in chain:
            pos = sample_pos.get(ann["sample_token"])
            if pos is None:
                raise GraphsimInputError(
                    f"{tables.file('sample_annotation')}: record '{ann['token']}': field 'sample_token' is not a "
                    f"sample of scene '{scene['name']}' where its instance starts"
                )
            if positions and pos <= positions[-1]:
                raise GraphsimInputError(
                    f"{tables.file('sample_annotation')}: record '{ann['token']}': its sample is not after the "
                    "previous annotation's (timestamps out of order along the prev/next chain)"
                )
            positions.append(pos)
        if category is None:
            continue
        ann_ns = key_ns[positions]
        frames = track_frames(np.array(positions), config.upsample_factor, config.max_gap_samples)
        q_ns = frame_ns[frames]
        ann_file = tables.file("sample_annotation")
        translation = vectors(chain, "translation", 3, ann_file)
        wlh = vectors(chain, "size", 3, ann_file)
        rotation = quaternions.normalize(vectors(chain, "rotation", 4, ann_file))
        xyz = lerp_at(ann_ns, translation, q_ns)
        size = lerp_at(ann_ns, wlh[:, [1, 0, 2]], q_ns)
        yaw = quaternions.yaw_rad(slerp_at(ann_ns, rotation, q_ns))
        track_ids.append(inst_token)
        categories.append(int(category))
        parts.append((frames, xyz, yaw, size))
    return LogTracks(ego=ego, objects=stack_tracks(track_ids, categories, parts))
