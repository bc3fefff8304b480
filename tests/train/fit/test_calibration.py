import math

import numpy as np
import pytest
from sklearn import metrics as skm

from graphsim.runtime.common.configio import load_config
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.train.fit.calibration import Calibration, LogitCalibration, fit_calibration, mean_nll, sigmoid
from graphsim.train.fit.trainer import TRAIN_CONFIGS, TrainConfig


def _miscalibrated(seed: int, n: int = 20_000, scale: float = 3.0, shift: float = 1.6):
    """Labels drawn from sigmoid(u); the "model" reports z = scale · u + shift (over-confident and
    shifted towards positives, as a class-weighted loss shifts it)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(-1.5, 1.5, n)
    y = (rng.random(n) < sigmoid(u)).astype(int)
    return y, scale * u + shift


@pytest.mark.parametrize("seed", range(3))
def test_logistic_calibration_recovers_the_true_map_and_lowers_held_out_nll(seed):
    y, z = _miscalibrated(seed)
    fit_y, fit_z, held_y, held_z = y[::2], z[::2], y[1::2], z[1::2]
    cal = fit_calibration(Calibration.LOGISTIC, fit_y, fit_z)
    # the inverse of z = 3u + 1.6 is u = z / 3 - 1.6 / 3; 10,000 windows pin it to a few hundredths
    assert cal.scale == pytest.approx(1 / 3, abs=0.03) and cal.bias == pytest.approx(-1.6 / 3, abs=0.08)
    assert cal.windows == fit_y.size and cal.positive_rate == pytest.approx(fit_y.mean())
    raw, calibrated = mean_nll(held_y, held_z), mean_nll(held_y, cal.logits(held_z))
    oracle = mean_nll(held_y, (held_z - 1.6) / 3)
    assert calibrated < raw - 0.1 and calibrated == pytest.approx(oracle, abs=2e-3)
    # monotone: the ranking (ROC-AUC) is unchanged, the ECE falls
    assert skm.roc_auc_score(held_y, cal.probabilities(held_z)) == pytest.approx(skm.roc_auc_score(held_y, held_z))


def test_temperature_lowers_nll_but_cannot_undo_a_shift():
    y, z = _miscalibrated(0)
    temp = fit_calibration(Calibration.TEMPERATURE, y, z)
    logistic = fit_calibration(Calibration.LOGISTIC, y, z)
    assert temp.bias == 0.0 and 0 < temp.scale < 1
    assert mean_nll(y, logistic.logits(z)) < mean_nll(y, temp.logits(z)) < mean_nll(y, z)
    # on an unshifted model, the temperature alone finds the scale
    y2, z2 = _miscalibrated(1, shift=0.0)
    assert fit_calibration(Calibration.TEMPERATURE, y2, z2).scale == pytest.approx(1 / 3, abs=0.03)


def test_calibrated_model_is_its_own_fixed_point_and_none_is_the_identity():
    rng = np.random.default_rng(4)
    z = rng.normal(0, 2, 30_000)
    y = (rng.random(z.size) < sigmoid(z)).astype(int)
    cal = fit_calibration(Calibration.LOGISTIC, y, z)
    assert cal.scale == pytest.approx(1.0, abs=0.05) and cal.bias == pytest.approx(0.0, abs=0.05)
    none = fit_calibration(Calibration.NONE, y, z)
    assert none.is_identity and none.windows == 0 and math.isnan(none.positive_rate)
    np.testing.assert_array_equal(none.probabilities(z), sigmoid(z))


def test_a_separable_validation_split_still_gives_a_finite_map():
    y = np.array([0, 0, 0, 1, 1, 1])
    cal = fit_calibration(Calibration.LOGISTIC, y, np.array([-3.0, -2, -1, 1, 2, 3]))
    assert math.isfinite(cal.scale) and cal.scale > 1 and math.isfinite(cal.bias)


def test_fit_and_map_reject_bad_input():
    with pytest.raises(GraphsimInputError, match="both classes"):
        fit_calibration(Calibration.LOGISTIC, np.zeros(4), np.arange(4.0))
    with pytest.raises(GraphsimInputError, match="finite"):
        fit_calibration(Calibration.TEMPERATURE, np.array([0, 1]), np.array([0.0, np.inf]))
    with pytest.raises(GraphsimInputError, match="equal"):
        fit_calibration(Calibration.LOGISTIC, np.array([0, 1]), np.array([0.0]))
    with pytest.raises(GraphsimInputError, match="inverted"):  # positives score lower: the map would flip them
        fit_calibration(Calibration.LOGISTIC, np.array([1, 1, 1, 0, 0, 0, 1, 0]), np.arange(8.0))
    with pytest.raises(GraphsimInputError, match="scale > 0"):
        LogitCalibration(Calibration.LOGISTIC, scale=0.0)
    with pytest.raises(GraphsimInputError, match="no bias"):
        LogitCalibration(Calibration.TEMPERATURE, scale=0.5, bias=0.1)
    with pytest.raises(GraphsimInputError, match="scale 1 and bias 0"):
        LogitCalibration(Calibration.NONE, scale=2.0)


def test_json_round_trip_and_malformed_entries_name_the_source():
    cal = LogitCalibration(Calibration.LOGISTIC, 0.4, -1.2, windows=500, positive_rate=0.17)
    assert LogitCalibration.from_json_dict(cal.to_json_dict(), "ckpt") == cal
    none = LogitCalibration.from_json_dict(LogitCalibration().to_json_dict(), "ckpt")
    assert none.is_identity and math.isnan(none.positive_rate)
    with pytest.raises(GraphsimInputError, match="ckpt: calibration must be a mapping"):
        LogitCalibration.from_json_dict({**cal.to_json_dict(), "extra": 1}, "ckpt")
    with pytest.raises(GraphsimInputError, match="ckpt: malformed"):
        LogitCalibration.from_json_dict({**cal.to_json_dict(), "method": "platt"}, "ckpt")


def test_train_config_names_the_calibration_and_rejects_unknown_values(tmp_path):
    assert TRAIN_CONFIGS["paper"].calibration is Calibration.NONE
    assert TRAIN_CONFIGS["tuned"].calibration is Calibration.LOGISTIC
    good = tmp_path / "good.yaml"
    good.write_text("calibration: temperature\nthreshold_rule: val_min_precision_recall\n")
    config = load_config(TrainConfig, good)
    assert config.calibration is Calibration.TEMPERATURE and config.threshold_rule.value == "val_min_precision_recall"
    for text, key in (("calibration: platt\n", "calibration"), ("threshold_rule: break_even\n", "threshold_rule")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(GraphsimInputError, match=key):
            load_config(TrainConfig, bad)
