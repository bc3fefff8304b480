"""Configuration of the simulated benchmark (loaded and saved via ``graphsim.runtime.common.configio``).

Every randomised quantity is drawn from a range given here, per scene, from a numpy generator
seeded by ``(seed, scene index)``, so a config plus a seed fully determines the benchmark.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from graphsim.runtime.common.configio import check_at_least
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.io.dataset_manifest import check_split_fractions
from graphsim.tools.sim.families import DEFAULT_FAMILIES, FAMILY_NAMES

STEP_LENGTH_S = 0.1  # 10 Hz: the paper's frame rate; SUMO is stepped at exactly this


def steps_of(duration_s: float) -> int:
    """Number of simulation steps in ``duration_s``."""
    return round(duration_s / STEP_LENGTH_S)


def _check_range(name: str, lo: float, hi: float, minimum: float = 0.0) -> None:
    if not minimum <= lo <= hi:
        raise GraphsimInputError(f"sim config '{name}': need {minimum} <= low <= high, got ({lo}, {hi})")


def _check_prob(name: str, p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise GraphsimInputError(f"sim config '{name}' must lie in [0, 1], got {p}")


@dataclass(frozen=True)
class NetworkConfig:
    """Urban road networks, varied per scene: a layout family per scene, then its streets.

    Attributes:
        families: Layout families (``graphsim.tools.sim.families.LayoutFamily`` values), assigned
            round-robin by scene index; ``("grid",)`` is the original grid-only benchmark.
        grid_columns: Range of junction columns (inclusive).
        grid_rows: Range of junction rows (inclusive).
        block_length_m: Range of one block's length, drawn per grid gap.
        four_lane_prob: Probability a street has two lanes per direction (else one).
        one_way_prob: Probability a street is one-way.
        bike_lane_prob: Probability a street has bike lanes.
        traffic_light_prob: Probability an inner junction is signalised.
        midblock_prob: Probability a long enough block gets an unsignalised mid-block crossing.
        midblock_min_block_m: Shortest block that can get a mid-block crossing.
        sidewalk_width_m: Range of sidewalk widths, drawn per street.
        speed_limits_mps: Speed limits to choose from, per street.
        heading_deg: Range of the heading every family but ``grid`` is rotated to, deg.
        shear_deg: Range of an irregular grid's shear (its non-right angle's deviation), deg.
        jitter_m: Range of an irregular grid's per-scene junction jitter (each junction moves up
            to this far along x and y), m.
        curve_prob: Probability an irregular grid's block is curved (shape points on an arc).
        curve_bulge_m: Range of a curved block's bulge at its middle, m.
        spider_arms: Range of a spider network's arms.
        spider_circles: Range of its rings.
        spider_radius_m: Range of its ring spacing, m.
        random_iterations: Range of netgenerate's random-network iterations (about its node count).
        arterial_blocks: Range of an arterial's blocks.
        arterial_lanes: Range of an arterial's lanes per direction.
        side_street_depth: Range of a side street's blocks on each side of the arterial (its
            outermost node is a dead end).
        t_junction_prob: Probability an arterial junction has a side street on one side only.
        back_street_prob: Probability two neighbouring side streets are linked by a back street.
        roundabout_arms: Range of a roundabout's arms.
        roundabout_radius_m: Range of its ring's radius, m.
        arm_length_m: Range of a roundabout arm's length, m.
    """

    families: tuple[str, ...] = DEFAULT_FAMILIES

    grid_columns: tuple[int, int] = (3, 4)
    grid_rows: tuple[int, int] = (3, 4)
    block_length_m: tuple[float, float] = (70.0, 140.0)
    four_lane_prob: float = 0.35
    one_way_prob: float = 0.25
    bike_lane_prob: float = 0.4
    traffic_light_prob: float = 0.6
    midblock_prob: float = 0.9
    midblock_min_block_m: float = 80.0
    sidewalk_width_m: tuple[float, float] = (2.0, 3.5)
    speed_limits_mps: tuple[float, ...] = (8.33, 11.11, 13.89)
    heading_deg: tuple[float, float] = (0.0, 180.0)
    shear_deg: tuple[float, float] = (5.0, 25.0)
    jitter_m: tuple[float, float] = (3.0, 10.0)
    curve_prob: float = 0.5
    curve_bulge_m: tuple[float, float] = (4.0, 12.0)
    spider_arms: tuple[int, int] = (4, 6)
    spider_circles: tuple[int, int] = (2, 3)
    spider_radius_m: tuple[float, float] = (70.0, 100.0)
    random_iterations: tuple[int, int] = (14, 22)
    arterial_blocks: tuple[int, int] = (3, 4)
    arterial_lanes: tuple[int, int] = (2, 3)
    side_street_depth: tuple[int, int] = (1, 2)
    t_junction_prob: float = 0.35
    back_street_prob: float = 0.7
    roundabout_arms: tuple[int, int] = (3, 5)
    roundabout_radius_m: tuple[float, float] = (14.0, 22.0)
    arm_length_m: tuple[float, float] = (80.0, 130.0)

    def __post_init__(self) -> None:
        if not self.families or len(set(self.families)) != len(self.families):
            raise GraphsimInputError(f"sim config 'families' must name distinct families, got {self.families}")
        for name in self.families:
            if name not in FAMILY_NAMES:
                raise GraphsimInputError(
                    f"sim config 'families': unknown family '{name}' (known: {', '.join(sorted(FAMILY_NAMES))})"
                )
        _check_range("heading_deg", *self.heading_deg, minimum=-360.0)
        _check_range("shear_deg", *self.shear_deg)
        _check_range("jitter_m", *self.jitter_m)
        _check_range("curve_bulge_m", *self.curve_bulge_m)
        _check_range("spider_arms", *self.spider_arms, minimum=3)
        _check_range("spider_circles", *self.spider_circles, minimum=1)
        _check_range("spider_radius_m", *self.spider_radius_m, minimum=30.0)
        _check_range("random_iterations", *self.random_iterations, minimum=2)
        _check_range("arterial_blocks", *self.arterial_blocks, minimum=2)
        _check_range("arterial_lanes", *self.arterial_lanes, minimum=1)
        _check_range("side_street_depth", *self.side_street_depth, minimum=1)
        _check_range("roundabout_arms", *self.roundabout_arms, minimum=3)
        _check_range("roundabout_radius_m", *self.roundabout_radius_m, minimum=8.0)
        _check_range("arm_length_m", *self.arm_length_m, minimum=30.0)
        if self.shear_deg[1] >= 60.0:
            raise GraphsimInputError(f"sim config 'shear_deg' must stay below 60, got {self.shear_deg}")
        for name in ("curve_prob", "back_street_prob", "t_junction_prob"):
            _check_prob(name, getattr(self, name))
        _check_range("grid_columns", *self.grid_columns, minimum=2)
        _check_range("grid_rows", *self.grid_rows, minimum=2)
        _check_range("block_length_m", *self.block_length_m, minimum=30.0)
        _check_range("sidewalk_width_m", *self.sidewalk_width_m, minimum=1.0)
        for name in ("four_lane_prob", "one_way_prob", "bike_lane_prob", "traffic_light_prob", "midblock_prob"):
            _check_prob(name, getattr(self, name))
        if not self.speed_limits_mps or min(self.speed_limits_mps) <= 0:
            raise GraphsimInputError("sim config 'speed_limits_mps' needs at least one positive speed")


@dataclass(frozen=True)
class DemandConfig:
    """Road users per scene; rates are per simulated second over the whole network.

    Attributes:
        car_rate_per_s: Passenger-car departures per second.
        bus_count: Buses per scene, each with two roadside stops.
        bicycle_rate_per_s: Bicycle departures per second.
        pedestrian_rate_per_s: Pedestrian (walk plan) departures per second, groups counted once.
        risky_fraction: Share of walkers with red-light / gap-accepting behaviour.
        curb_stander_fraction: Share of walkers who stop at a kerb and then walk on without crossing.
        street_crosser_fraction: Probability an errand stage heads for the opposite sidewalk.
        group_fraction: Share of walk plans that are groups of 2–4 walking together.
        curb_stop_s: Range of a curb-stander's stop duration.
        parked_per_edge: Expected parked cars per edge with on-street parking.
        parking_edge_fraction: Share of edges with on-street parking.
        stopped_vehicle_count: Vehicles stopping on their lane (deliveries) per scene.
        stop_duration_s: Range of such a stop's duration.
        pedestrian_prefill_s: Walkers depart this long before recording starts, spread out, so the
            sidewalks are populated from the first frame.
    """

    car_rate_per_s: float = 0.55
    bus_count: int = 2
    bicycle_rate_per_s: float = 0.08
    pedestrian_rate_per_s: float = 1.2
    risky_fraction: float = 0.3
    curb_stander_fraction: float = 0.1
    street_crosser_fraction: float = 0.75
    group_fraction: float = 0.15
    curb_stop_s: tuple[float, float] = (10.0, 40.0)
    parked_per_edge: float = 2.0
    parking_edge_fraction: float = 0.3
    stopped_vehicle_count: int = 2
    stop_duration_s: tuple[float, float] = (15.0, 45.0)
    pedestrian_prefill_s: float = 40.0

    def __post_init__(self) -> None:
        rates = ("car_rate_per_s", "bicycle_rate_per_s", "pedestrian_rate_per_s", "parked_per_edge")
        check_at_least(self, rates, 0, "sim config")
        for name in (
            "risky_fraction",
            "curb_stander_fraction",
            "street_crosser_fraction",
            "group_fraction",
            "parking_edge_fraction",
        ):
            _check_prob(name, getattr(self, name))
        if self.risky_fraction + self.curb_stander_fraction > 1.0:
            raise GraphsimInputError("sim config: risky_fraction + curb_stander_fraction must not exceed 1")
        _check_range("curb_stop_s", *self.curb_stop_s)
        _check_range("stop_duration_s", *self.stop_duration_s)
        if self.bus_count < 0 or self.stopped_vehicle_count < 0 or self.pedestrian_prefill_s < 0:
            raise GraphsimInputError("sim config: counts and pedestrian_prefill_s must be >= 0")


@dataclass(frozen=True)
class PerceptionConfig:
    """What an ego perceives. Noise and dropouts are on by default; off gives ground truth.

    Attributes:
        range_m: Objects within this distance of the ego's box centre are tracked.
        position_noise: Add Gaussian noise to every object's position.
        position_noise_std_m: Its standard deviation per axis.
        dropouts: Occasionally lose a track for a few frames.
        dropout_start_prob: Per object and frame, probability a dropout starts.
        dropout_frames: Range of a dropout's length in frames (inclusive).
    """

    range_m: float = 80.0
    position_noise: bool = True
    position_noise_std_m: float = 0.08
    dropouts: bool = True
    dropout_start_prob: float = 0.005
    dropout_frames: tuple[int, int] = (1, 5)

    def __post_init__(self) -> None:
        if self.range_m <= 0 or self.position_noise_std_m < 0:
            raise GraphsimInputError("sim config: range_m must be > 0 and position_noise_std_m >= 0")
        _check_prob("dropout_start_prob", self.dropout_start_prob)
        _check_range("dropout_frames", *self.dropout_frames, minimum=1)


@dataclass(frozen=True)
class LabelConfig:
    """The benchmark's crossing label (see ``docs/data.md``).

    Attributes:
        front_view_half_angle_deg: Half opening of the ego's front-view sector.
        front_view_range_m: Range of the front view, from the ego's box centre.
        route_ahead_m: A crossing counts when it lies on the ego's route this far ahead of its front bumper.
    """

    front_view_half_angle_deg: float = 60.0
    front_view_range_m: float = 50.0
    route_ahead_m: float = 50.0

    def __post_init__(self) -> None:
        if not 0 < self.front_view_half_angle_deg <= 180 or self.front_view_range_m <= 0 or self.route_ahead_m <= 0:
            raise GraphsimInputError(f"invalid label config: {self}")


@dataclass(frozen=True)
class SimConfig:
    """The whole benchmark.

    Attributes:
        scenes: Number of generated scenes.
        seed: Master seed; scene ``i`` uses seeds derived from ``(seed, i)``.
        duration_s: Recorded simulated time per scene.
        warmup_s: Simulated time before recording starts (traffic builds up).
        egos_per_scene: Most ego vehicles recorded per scene.
        ego_min_route_m: An ego's route must be at least this long.
        ego_min_frames: Logs of egos that leave sooner are dropped (and counted in the manifest).
        ego_min_crossings: An ego's route must pass at least this many pedestrian crossings (0: any
            route); raises the positive rate of scenarios whose cars rarely meet crossings.
        split: Fractions of scenes for train / val / test (fixed by scene index; a bring-your-own
            scenario splits its ego logs instead), see :func:`graphsim.runtime.io.dataset_manifest.split_sizes`.
        test_family: Leave-one-family-out: the scenes of this layout family are the whole test
            split and the others split into train / val by scene with ``split``'s train and val
            shares (``""``: split by scene). See :func:`graphsim.runtime.io.dataset_manifest.family_split`.
        network: Network generation.
        demand: Traffic demand.
        perception: What each ego perceives.
        labels: The crossing label.
    """

    scenes: int = 14
    seed: int = 0
    duration_s: float = 150.0
    warmup_s: float = 20.0
    egos_per_scene: int = 8
    ego_min_route_m: float = 250.0
    ego_min_frames: int = 50
    ego_min_crossings: int = 0
    split: tuple[float, float, float] = (0.7, 0.15, 0.15)
    test_family: str = ""
    network: NetworkConfig = field(default_factory=NetworkConfig)
    demand: DemandConfig = field(default_factory=DemandConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    labels: LabelConfig = field(default_factory=LabelConfig)

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.egos_per_scene < 1:
            raise GraphsimInputError("sim config: scenes and egos_per_scene must be >= 1")
        if self.duration_s <= 0 or self.warmup_s < 0 or self.ego_min_frames < 1:
            raise GraphsimInputError("sim config: duration_s must be > 0, warmup_s >= 0, ego_min_frames >= 1")
        if self.seed < 0 or self.ego_min_crossings < 0:
            raise GraphsimInputError("sim config: 'seed' and 'ego_min_crossings' must be >= 0")
        check_split_fractions(self.split, "sim config 'split'")
        if self.test_family and self.test_family not in self.network.families:
            raise GraphsimInputError(
                f"sim config 'test_family': '{self.test_family}' is not one of the benchmark's families "
                f"({', '.join(self.network.families)})"
            )
