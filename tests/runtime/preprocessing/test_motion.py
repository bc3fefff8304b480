import numpy as np

from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.motion import SPEED_TIE_MPS, is_moving
from graphsim.runtime.preprocessing.preprocessor import speeds_mps


def test_a_speed_a_few_ulps_below_the_threshold_is_moving_and_a_slower_one_is_not():
    speed = np.array([0.2 - 1e-12, 0.2, 0.2 + 1e-12, 0.2 - 2 * SPEED_TIE_MPS, 0.0])
    np.testing.assert_array_equal(is_moving(speed, 0.2), [True, True, True, False, False])


def _rotated(xy_m: np.ndarray, angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.stack([c * xy_m[..., 0] - s * xy_m[..., 1], s * xy_m[..., 0] + c * xy_m[..., 1]], axis=-1)


def test_the_moving_flag_of_centimetre_tracks_at_the_threshold_is_the_same_in_every_rotated_world():
    # 200 objects stepping exactly 2 cm per 0.1 s (the pedestrian threshold 0.2 m/s) along a grid axis,
    # from centimetre positions, as SUMO writes them
    rng = np.random.default_rng(0)
    start = np.round(rng.uniform(-300, 300, size=(200, 2)), 2)
    axis = np.where(rng.random(200) < 0.5, 0, 1)
    xy = np.repeat(start[None], 5, axis=0)
    xy[np.arange(5)[:, None], np.arange(200)[None], axis[None]] += np.round(0.02 * np.arange(5), 2)[:, None]
    present = np.ones((5, 200), dtype=bool)
    cfg = PreprocessConfig()
    flags = is_moving(speeds_mps(xy, present, cfg)[1:], 0.2)
    assert flags.all()
    naive_flips = 0
    for angle in rng.uniform(0, 2 * np.pi, 16):
        speed = speeds_mps(_rotated(xy, angle), present, cfg)[1:]
        np.testing.assert_array_equal(is_moving(speed, 0.2), flags)
        naive_flips += int(((speed >= 0.2) != flags).sum())
    assert naive_flips > 0  # a bare comparison does flip some of them
