"""The ego pose at a tracks frame's stamp."""

from graphsim.runtime.ros2.cdr import PoseStamp
from graphsim.runtime.ros2.ego import EgoBuffer


def pose(t_ns: int, x: float, qz: float = 0.0) -> PoseStamp:
    return PoseStamp(t_ns, "map", "base_link", (x, 2 * x, 0.0), (0.0, 0.0, qz, 1.0), (x, 0.0, 0.0))


def test_interpolates_between_and_holds_outside():
    ego = EgoBuffer()
    assert ego.at(5) is None
    ego.add(pose(100, 1.0, 0.1))
    ego.add(pose(200, 3.0, 0.2))
    assert ego.at(100) == pose(100, 1.0, 0.1)
    mid = ego.at(175)
    assert mid.stamp_ns == 175 and mid.position_m == (2.5, 5.0, 0.0)
    assert mid.orientation == (0.0, 0.0, 0.2, 1.0) and mid.twist_linear_mps == (3.0, 0.0, 0.0)  # the nearer pose's
    assert ego.at(50) == pose(100, 1.0, 0.1) and ego.at(900) == pose(200, 3.0, 0.2)  # held, own stamps


def test_no_interpolation_across_a_gap_and_a_restart_clears():
    ego = EgoBuffer()
    ego.add(pose(0, 0.0))
    ego.add(pose(1_000, 10.0))
    assert ego.at(300, max_gap_ns=500) == pose(0, 0.0)
    assert ego.at(300, max_gap_ns=5_000).position_m == (3.0, 6.0, 0.0)
    ego.add(pose(1_000, 11.0))  # same stamp: replaces
    assert ego.at(1_000) == pose(1_000, 11.0)
    ego.add(pose(10, 5.0))  # older than the newest: the source restarted
    assert ego.at(1_000) == pose(10, 5.0)


def test_bounded():
    ego = EgoBuffer(max_poses=3)
    for k in range(10):
        ego.add(pose(k, float(k)))
    assert ego.at(0) == pose(7, 7.0)
