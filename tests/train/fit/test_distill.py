import dataclasses

import numpy as np
import pytest
import torch

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame, PreprocessConfig
from graphsim.train.data.config import Split
from graphsim.train.data.windows import prepare_dataset
from graphsim.train.fit.augment import Augmentation
from graphsim.train.fit.calibration import Calibration, LogitCalibration
from graphsim.train.fit.checkpoint import load_checkpoint, save_checkpoint
from graphsim.train.fit.distill import teacher_probabilities
from graphsim.train.fit.runs import fit
from graphsim.train.fit.trainer import TRAIN_CONFIGS, predict_logits
from graphsim.train.models.choice import ModelChoice

CFG = dataclasses.replace(TRAIN_CONFIGS["tuned"], epochs=1, batch_size=16)


@pytest.fixture(scope="module")
def prepared(synth_data):
    return prepare_dataset(synth_data, PreprocessConfig(), progress=False)


@pytest.fixture(scope="module")
def teachers(prepared, tmp_path_factory):
    runs = []
    for seed in (0, 1):
        model = fit(ModelChoice.GRAPHSIM, prepared, dataclasses.replace(CFG, seed=seed), progress=False)
        run = tmp_path_factory.mktemp(f"teacher{seed}")
        save_checkpoint(
            run,
            model.torch_model,
            model.model_config,
            prepared.preprocess,
            model.threshold,
            "h",
            f"t{seed}",
            calibration=LogitCalibration(Calibration.LOGISTIC, scale=2.0, bias=-1.0, windows=10, positive_rate=0.2),
        )
        runs.append((str(run), model))
    return runs


def test_teacher_probabilities_are_the_sigmoid_of_the_mean_uncalibrated_logit(prepared, teachers):
    train = prepared.get(Split.TRAIN)
    got = teacher_probabilities(tuple(run for run, _ in teachers), train, prepared.preprocess)
    raw = np.mean([predict_logits(m.torch_model, train) for _, m in teachers], axis=0)
    np.testing.assert_allclose(got, 1 / (1 + np.exp(-raw)), atol=1e-6)
    assert load_checkpoint(teachers[0][0])[0].scale == 2.0  # a calibrated teacher: its calibration is not used


def test_distillation_weight_zero_is_plain_training_and_a_positive_weight_is_not(prepared, teachers):
    plain = teachers[0][1].torch_model.state_dict()  # seed 0 of CFG without teachers
    runs = tuple(run for run, _ in teachers)
    zero = fit(
        ModelChoice.GRAPHSIM, prepared, dataclasses.replace(CFG, distill_from=runs, distill_weight=0.0), progress=False
    ).torch_model.state_dict()
    half = fit(ModelChoice.GRAPHSIM, prepared, dataclasses.replace(CFG, distill_from=runs), progress=False)
    assert all(torch.equal(plain[k], zero[k]) for k in plain)
    assert any(not torch.equal(plain[k], half.torch_model.state_dict()[k]) for k in plain)


def test_a_teacher_with_other_preprocessing_is_refused_by_name(synth_data, teachers):
    other = prepare_dataset(
        synth_data,
        PreprocessConfig(feature_frame=FeatureFrame.EGO_HEADING, dynamics_frame=DynamicsFrame.TARGET_RELATIVE),
        progress=False,
    )
    run = teachers[0][0]
    with pytest.raises(GraphsimInputError, match=f"{run}: teacher preprocessing differs"):
        teacher_probabilities((run,), other.get(Split.TRAIN), other.preprocess)
    with pytest.raises(GraphsimInputError, match="at least one teacher"):
        teacher_probabilities((), other.get(Split.TRAIN), other.preprocess)


@pytest.mark.parametrize(
    "change", [{"distill_from": ("RUN",)}, {"augmentation": Augmentation.MIRROR}], ids=["distill", "mirror"]
)
def test_the_logistic_regression_refuses_options_it_cannot_take(prepared, change):
    with pytest.raises(GraphsimInputError, match="'distill_from' and 'augmentation' need a network"):
        fit(ModelChoice.LOGREG, prepared, dataclasses.replace(CFG, **change), progress=False)
