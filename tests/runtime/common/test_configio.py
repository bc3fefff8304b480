import json

import pytest

from graphsim.runtime.common.configio import check_above, check_at_least, from_dict, load_config, to_dict, to_json
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import (
    ClassThresholds,
    ImportanceSign,
    PreprocessConfig,
    VehicleSplit,
)


def test_round_trip_preserves_every_field():
    cfg = PreprocessConfig(importance_sign=ImportanceSign.FLIPPED, dbscan_eps_m=ClassThresholds(1.0, 8.0, 4.0))
    assert from_dict(PreprocessConfig, json.loads(to_json(cfg))) == cfg


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        ({"window_frame": 5}, "window_frame"),
        ({"dbscan_eps_m": {"pedestrians": 1.0}}, "dbscan_eps_m.pedestrians"),
        ({"vehicle_split": "2means"}, "vehicle_split"),
        ({"window_frames": "five"}, "window_frames"),
        ({"ego_in_clustering": 1}, "ego_in_clustering"),
    ],
    ids=["unknown-key", "unknown-nested-key", "bad-enum", "bad-int", "int-for-bool"],
)
def test_bad_keys_and_values_are_rejected_by_name(data, fragment):
    with pytest.raises(GraphsimInputError, match=fragment):
        from_dict(PreprocessConfig, data)


def test_invariants_checked_after_loading():
    with pytest.raises(GraphsimInputError, match="max_nodes"):
        from_dict(PreprocessConfig, {"max_nodes": 1})


@pytest.mark.parametrize("suffix", [".json", ".yaml"])
def test_load_config_from_file(tmp_path, suffix):
    path = tmp_path / f"cfg{suffix}"
    body = {"vehicle_split": "kmeans", "split_angle_deg": 30}
    if suffix == ".json":
        path.write_text(json.dumps(body))
    else:
        path.write_text("vehicle_split: kmeans\nsplit_angle_deg: 30\n")
    cfg = load_config(PreprocessConfig, path)
    assert cfg.vehicle_split is VehicleSplit.KMEANS
    assert cfg.split_angle_deg == 30.0
    assert to_dict(cfg)["vehicle_split"] == "kmeans"


def test_load_config_names_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"unknown": 1}')
    with pytest.raises(GraphsimInputError, match=r"broken\.json"):
        load_config(PreprocessConfig, path)


def test_check_at_least_names_the_first_field_below_the_minimum():
    class Sizes:
        a, b, c = 3, 0, -1

    check_at_least(Sizes(), ("a",), 1, "demo config")
    check_at_least(Sizes(), ("a", "b"), 0, "demo config")
    with pytest.raises(GraphsimInputError, match=r"^demo config 'b' must be >= 1, got 0$"):
        check_at_least(Sizes(), ("a", "b", "c"), 1, "demo config")


def test_check_above_names_the_first_field_not_above_the_bound_nan_included():
    class Durations:
        a, b, c = 0.5, float("nan"), 0.0

    check_above(Durations(), ("a",), 0, "demo config")
    with pytest.raises(GraphsimInputError, match=r"^demo config 'b' must be > 0, got nan$"):
        check_above(Durations(), ("a", "b", "c"), 0, "demo config")
    with pytest.raises(GraphsimInputError, match=r"^demo config 'c' must be > 0, got 0.0$"):
        check_above(Durations(), ("a", "c"), 0, "demo config")
