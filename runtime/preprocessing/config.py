"""Preprocessing configuration: every choice the Graph-SIM paper leaves open, in one place.

Each field names the ``docs/method.md`` item it settles. Defaults follow the paper where
its literal reading is meaningful and document the choice where it is not; the alternatives
are named enum values so the ablations (``graphsim eval --tables``) can measure them. The
config travels inside every exported model (ONNX metadata), so a deployed model always
preprocesses the way it was trained.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from graphsim.runtime.common.configio import to_dict
from graphsim.runtime.common.errors import GraphsimInputError


class SpeedMode(enum.Enum):
    """method.md item 1: eq. 1 divides displacement by the frame rate."""

    MPS = "mps"  # displacement × frame rate: m/s, what the 0.2 / 2 / 2 m/s thresholds mean
    PAPER = "paper"  # displacement / frame rate, the literal equation


class TargetEdgeRule(enum.Enum):
    """method.md item 3: which rule sets the target's row/column when it shares a cluster."""

    IMPORTANCE = "importance"  # B[0,i], D[0,i] from the relative-importance formula always
    CLUSTER = "cluster"  # B = D = 0 (A = 1) with objects in the target's own cluster


class Clustering(enum.Enum):
    """Which clustering stages run (Table II ablation)."""

    FULL = "full"  # class → speed → DBSCAN → orientation split (the paper)
    NO_PED_ORIENTATION = "no_ped_orientation"  # as FULL without the moving-pedestrian split
    NONE = "none"  # no clusters: the pedestrian-centric star graph only


class PedOrientationClosure(enum.Enum):
    """method.md item 4: making the pairwise facing/approaching rule a partition."""

    COMPONENTS = "components"  # connected components of "together" among DBSCAN-neighbour pairs
    CLUSTER_COMPONENTS = "cluster_components"  # components of "together" among all pairs of a cluster


class VehicleSplit(enum.Enum):
    """method.md item 5: 2-means on unit orientation vectors of vehicle / bicycle clusters."""

    KMEANS = "kmeans"  # literal: every cluster with two distinct headings is split
    ANGLE_THRESHOLD = "angle_threshold"  # split only if the two centroids differ > split_angle_deg


class RelativeXY(enum.Enum):
    """method.md item 6: eq. 7 maps signed x, y offsets "to range from 0 to 1"."""

    SIGNED = "signed"  # clip(d, -20, 20) / 20 ∈ [-1, 1]
    UNIT = "unit"  # (clip(d, -20, 20) + 20) / 40 ∈ [0, 1]
    PAPER = "paper"  # min(d, 20) / 20, literal (unbounded below)


class ImportanceSign(enum.Enum):
    """method.md item 7: sign convention of the along-lane distance in B[0, i]."""

    PAPER = "paper"  # d > 0 approaching ⇒ larger B ⇒ smaller edge weight (literal)
    FLIPPED = "flipped"  # d > 0 passed ⇒ approaching objects get the larger edge weight


class DynamicsFrame(enum.Enum):
    """method.md item 9: coordinates of the pedestrian / ego dynamics vectors (III-F)."""

    GLOBAL = "global"  # map x, y and per-frame displacement × 1000 (literal)
    TARGET_RELATIVE = "target_relative"  # relative to the target's last position, velocity in m/s


class FeatureFrame(enum.Enum):
    """Axes of the node x, y offsets and of the dynamics vectors (rotation invariance).

    The paper's relative x, y (eq. 7) and its velocities are in the map's axes: translation
    invariant only, so a rotated world changes the inputs. A heading frame rotates both by minus
    an angle that turns with the world, so any rigid motion of tracks, ego and map together
    leaves every input unchanged (``graphsim.runtime.preprocessing.frames``).
    """

    MAP = "map"  # map axes (literal)
    TARGET_HEADING = "target_heading"  # x along the target's reported heading in the window's last frame
    EGO_HEADING = "ego_heading"  # x along the ego's heading in the window's last frame


class AdjacencyNorm(enum.Enum):
    """method.md item 10: normalisation of A before Z = A V W."""

    SYMMETRIC = "symmetric"  # D^-1/2 A D^-1/2 (A already has ones on the diagonal; Kipf & Welling)
    LAPLACIAN = "laplacian"  # I - D^-1/2 A D^-1/2 of A without self loops (Social-STGCNN code)
    NONE = "none"  # A as the paper writes it


class EdgeWeights(enum.Enum):
    """How the target's edges are weighted."""

    IMPORTANCE = "importance"  # A = (1 - B) ⊙ (1 - D) (Graph-SIM)
    INVERSE_DISTANCE = "inverse_distance"  # 1 / ||l_0 - l_i|| star graph (Social-STGCNN baseline)


class NodeFeatures(enum.Enum):
    """Node feature layout."""

    GRAPHSIM = "graphsim"  # 35 values: 5 sections × [stationary, moving, x, y, speed, length, width]
    LOCATION = "location"  # 2 values: relative x, y (Social-STGCNN baseline)


class TargetMapContext(enum.Enum):
    """Map context appended to the target node's features (beyond the paper; its layout keeps none).

    ``KERB_CROSSWALK`` appends three per-frame values to node 0 (zero on every other node):
    the distance to the nearest kerb (the boundary of the union of the drivable-area polygons) and
    to the nearest crosswalk (0 inside one), each ``min(d, d_thresh_m) / d_thresh_m`` like eq. 7,
    and an on-road flag (``LaneIndex.is_drivable``). Distances and containment do not change under
    rigid motions of the world, so every heading frame stays invariant
    (``graphsim.runtime.preprocessing.map_context``). ``KERB_CROSSWALK_EGO_PATH`` adds two more: the
    target's distance to the ego's lane corridor and the arc ahead of the ego along it (distances
    and arcs along lanes, invariant alike).
    """

    NONE = "none"  # the paper's node features only
    KERB_CROSSWALK = "kerb_crosswalk"  # + [kerb distance, crosswalk distance, on road] on the target node
    # + [distance to the ego's lane corridor, arc ahead of the ego along it]: where the target stands
    # relative to the road ahead of the ego, whatever the layout's curvature
    KERB_CROSSWALK_EGO_PATH = "kerb_crosswalk_ego_path"


class DrivingSide(enum.Enum):
    """A driving-side input on the target node (beyond the paper): the side of the road traffic keeps.

    A mirror image of right-hand traffic is left-hand traffic, so a model trained with mirror images
    (``augmentation: mirror``) and this column sees both sides, told apart: the column is flipped
    with every mirrored window. ``RIGHT`` writes 0 and ``LEFT`` 1 in the node row's last column on
    node 0 (zero on every other node); ``NONE`` adds no column.
    """

    NONE = "none"  # no driving-side input (the paper)
    RIGHT = "right"  # traffic keeps right (the simulated benchmark, Germany, the US): 0
    LEFT = "left"  # traffic keeps left (the UK, Japan): 1


# Columns the map context adds after the node layout's own (TargetMapContext.KERB_CROSSWALK).
MAP_CONTEXT_COLUMNS = 3
_CONTEXT_COLUMNS = {
    TargetMapContext.NONE: 0,
    TargetMapContext.KERB_CROSSWALK: MAP_CONTEXT_COLUMNS,
    TargetMapContext.KERB_CROSSWALK_EGO_PATH: MAP_CONTEXT_COLUMNS + 2,  # + the ego-path pair
}


def map_context_columns(context: TargetMapContext) -> int:
    """Columns ``context`` appends after the node layout's own."""
    return _CONTEXT_COLUMNS[context]


@dataclass(frozen=True)
class ClassThresholds:
    """A value per road-user class (pedestrian, vehicle, bicycle)."""

    pedestrian: float
    vehicle: float
    bicycle: float

    def __post_init__(self) -> None:
        if min(self.pedestrian, self.vehicle, self.bicycle) < 0:
            raise GraphsimInputError(f"class thresholds must be >= 0: {self}")


@dataclass(frozen=True)
class FeatureScales:
    """Training-set maxima that rescale speed, length and width to [0, 1] (Section III-D).

    Fitted on the training windows (``graphsim.train``) and saved with the model.
    """

    speed_mps: float = 15.0
    length_m: float = 12.0
    width_m: float = 3.0

    def __post_init__(self) -> None:
        if min(self.speed_mps, self.length_m, self.width_m) <= 0:
            raise GraphsimInputError(f"feature scales must be > 0: {self}")


@dataclass(frozen=True)
class PreprocessConfig:
    """All preprocessing parameters. Defaults are the paper's values (Sections III-C..III-F).

    Attributes:
        window_frames: T, observed frames per window.
        frame_rate_hz: Frame rate of the window grid, Hz.
        speed_mode: method.md item 1.
        speed_threshold_mps: Moving if speed >= threshold (0.2 / 2 / 2 m/s).
        dbscan_eps_m: DBSCAN neighbourhood radius (1.5 / 10 / 5 m), MinPts = 1.
        ego_in_clustering: method.md item 2: the ego takes part in vehicle clustering.
        clustering: Which clustering stages run.
        ped_orientation_closure: method.md item 4.
        vehicle_split: method.md item 5.
        split_angle_deg: Threshold for ``VehicleSplit.ANGLE_THRESHOLD``.
        target_edge_rule: method.md item 3.
        d_thresh_m: The 20 m threshold of eq. 7 and of B and D.
        relative_xy: method.md item 6.
        importance_sign: method.md item 7.
        off_road_importance: B[0, i] for objects off the drivable area (0.5).
        lane_search_radius_m: method.md item 8: a target farther than this from every lane has no
            reference lane and all its B[0, i] are ``off_road_importance``.
        dynamics_frame: method.md item 9.
        velocity_scale: Factor on the per-frame displacement in ``GLOBAL`` dynamics (1000).
        feature_frame: Axes of node offsets and dynamics; a heading frame needs
            ``TARGET_RELATIVE`` dynamics (global positions are not invariant in any axes).
        adjacency_norm: method.md item 10.
        edge_weights: Graph-SIM's A or the Social-STGCNN 1/d star graph.
        node_features: 35-value Graph-SIM features or 2-value locations.
        target_map_context: Map context columns appended to every node row, filled on the
            target node only (beyond the paper; ``NONE`` keeps its layout; ``map_context_columns``).
        node_radius_m: method.md item 11: objects within this distance of the target in any frame
            of the window become nodes.
        max_nodes: method.md item 11: at most this many nodes per target (target and ego
            included); the nearest (minimum distance over the window) are kept.
        ego_always_node: The ego is a node whatever its distance (its own feature section).
        scales: Feature scales (speed, length, width maxima).
        driving_side: A driving-side column after the map context's (:class:`DrivingSide`; beyond
            the paper, ``NONE`` adds none).
    """

    window_frames: int = 5
    frame_rate_hz: float = 10.0
    speed_mode: SpeedMode = SpeedMode.MPS
    speed_threshold_mps: ClassThresholds = field(default_factory=lambda: ClassThresholds(0.2, 2.0, 2.0))
    dbscan_eps_m: ClassThresholds = field(default_factory=lambda: ClassThresholds(1.5, 10.0, 5.0))
    ego_in_clustering: bool = True
    clustering: Clustering = Clustering.FULL
    ped_orientation_closure: PedOrientationClosure = PedOrientationClosure.COMPONENTS
    vehicle_split: VehicleSplit = VehicleSplit.ANGLE_THRESHOLD
    split_angle_deg: float = 45.0
    target_edge_rule: TargetEdgeRule = TargetEdgeRule.IMPORTANCE
    d_thresh_m: float = 20.0
    relative_xy: RelativeXY = RelativeXY.SIGNED
    importance_sign: ImportanceSign = ImportanceSign.PAPER
    off_road_importance: float = 0.5
    lane_search_radius_m: float = 30.0
    dynamics_frame: DynamicsFrame = DynamicsFrame.GLOBAL
    velocity_scale: float = 1000.0
    feature_frame: FeatureFrame = FeatureFrame.MAP
    adjacency_norm: AdjacencyNorm = AdjacencyNorm.SYMMETRIC
    edge_weights: EdgeWeights = EdgeWeights.IMPORTANCE
    node_features: NodeFeatures = NodeFeatures.GRAPHSIM
    target_map_context: TargetMapContext = TargetMapContext.NONE
    node_radius_m: float = 30.0
    max_nodes: int = 48
    ego_always_node: bool = True
    scales: FeatureScales = field(default_factory=FeatureScales)
    driving_side: DrivingSide = DrivingSide.NONE

    def __post_init__(self) -> None:
        if self.window_frames < 2:
            raise GraphsimInputError(f"window_frames must be >= 2, got {self.window_frames}")
        if self.frame_rate_hz <= 0:
            raise GraphsimInputError(f"frame_rate_hz must be > 0, got {self.frame_rate_hz}")
        if self.d_thresh_m <= 0 or self.node_radius_m <= 0 or self.lane_search_radius_m <= 0:
            raise GraphsimInputError("d_thresh_m, node_radius_m and lane_search_radius_m must be > 0")
        if self.max_nodes < 2:
            raise GraphsimInputError(f"max_nodes must be >= 2 (target and ego), got {self.max_nodes}")
        if not 0.0 <= self.off_road_importance <= 1.0:
            raise GraphsimInputError(f"off_road_importance must lie in [0, 1], got {self.off_road_importance}")
        if self.feature_frame is not FeatureFrame.MAP and self.dynamics_frame is DynamicsFrame.GLOBAL:
            raise GraphsimInputError(
                f"feature_frame '{self.feature_frame.value}' needs dynamics_frame 'target_relative': "
                "global map coordinates are not invariant in any axes"
            )
        if not 0.0 < self.split_angle_deg < 180.0:
            raise GraphsimInputError(f"split_angle_deg must lie in (0, 180), got {self.split_angle_deg}")

    @property
    def num_node_features(self) -> int:
        """Q: 35 for Graph-SIM features, 2 for location-only nodes, plus the map context's columns
        and the driving-side column.

        The model's input width follows from this (``graphsim.train.models.registry.build_model``).
        """
        side = 0 if self.driving_side is DrivingSide.NONE else 1
        return self.num_layout_features + map_context_columns(self.target_map_context) + side

    @property
    def num_layout_features(self) -> int:
        """Columns of the node layout itself (35 or 2), before any map context."""
        return 35 if self.node_features is NodeFeatures.GRAPHSIM else 2

    def to_stable_dict(self) -> dict:
        """``configio.to_dict`` without the fields added after models shipped, where they hold their
        defaults: the metadata of a re-exported model and the window-cache keys of configs that
        predate those fields stay byte-identical."""
        d = to_dict(self)
        defaults = to_dict(PreprocessConfig())
        for name in _LATER_FIELDS:
            if d[name] == defaults[name]:
                del d[name]
        return d

    @property
    def frame_period_ns(self) -> int:
        """Nominal spacing of the window grid, ns."""
        return round(1e9 / self.frame_rate_hz)


# PreprocessConfig fields added after the shipped models (see PreprocessConfig.to_stable_dict).
_LATER_FIELDS = ("target_map_context", "driving_side")
