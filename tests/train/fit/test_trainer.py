import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.data.config import Split
from graphsim.train.data.windows import prepare_dataset
from graphsim.train.fit.augment import Augmentation
from graphsim.train.fit.averaging import WeightAveraging
from graphsim.train.fit.runs import fit
from graphsim.train.fit.trainer import (
    TRAIN_CONFIGS,
    BatchOrder,
    LrSchedule,
    TrainConfig,
    class_weights,
    epoch_batches,
    lr_factor,
    predict,
    resolve_train_config,
    to_tensors,
    train_model,
)
from graphsim.train.models.choice import ModelChoice


@pytest.fixture(scope="module")
def prepared(synth_data):
    return prepare_dataset(synth_data, PreprocessConfig(), progress=False)


def test_paper_config_is_the_papers():
    cfg = TRAIN_CONFIGS["paper"]
    assert (cfg.learning_rate, cfg.batch_size, cfg.epochs, cfg.class_weighting) == (2e-6, 16, 10, True)
    assert resolve_train_config("tuned") is TRAIN_CONFIGS["tuned"]
    with pytest.raises(GraphsimInputError, match="unknown train config"):
        resolve_train_config("fast")
    with pytest.raises(GraphsimInputError, match=r"^train config 'batch_size' must be >= 1, got 0$"):
        TrainConfig(batch_size=0)


def test_the_shipped_defaults_train_config_is_tuned_with_weight_averaging_and_its_mirror_variant_adds_mirror():
    configs = Path(__file__).parents[3] / "train" / "configs"
    want = dataclasses.replace(TRAIN_CONFIGS["tuned"], weight_averaging=WeightAveraging.EMA, ema_decay=0.999)
    assert resolve_train_config(str(configs / "default_train.yaml")) == want
    mirror = dataclasses.replace(want, augmentation=Augmentation.MIRROR)
    assert resolve_train_config(str(configs / "default_train_mirror.yaml")) == mirror


def test_cosine_schedule_falls_from_the_learning_rate_to_zero_and_constant_stays():
    total = 90
    factors = [lr_factor(LrSchedule.COSINE, step, total) for step in range(total)]
    assert factors[0] == 1.0 and factors[45] == pytest.approx(0.5) and 0 < factors[-1] < 1e-3
    assert all(a > b for a, b in itertools.pairwise(factors))
    assert {lr_factor(LrSchedule.CONSTANT, step, total) for step in range(total)} == {1.0}


def test_cosine_schedule_trains_other_weights_than_the_constant_rate(prepared):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tuned"], epochs=1, batch_size=16)
    constant = fit(ModelChoice.GRAPHSIM, prepared, cfg, progress=False).torch_model.state_dict()
    cosine = fit(
        ModelChoice.GRAPHSIM, prepared, dataclasses.replace(cfg, lr_schedule=LrSchedule.COSINE), progress=False
    ).torch_model.state_dict()
    assert any(not torch.equal(constant[k], cosine[k]) for k in constant)


def test_weight_averaging_keeps_an_average_and_at_zero_decay_the_plain_run(prepared):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tuned"], epochs=1, batch_size=16)
    plain = fit(ModelChoice.GRAPHSIM, prepared, cfg, progress=False)
    ema = dataclasses.replace(cfg, weight_averaging=WeightAveraging.EMA)
    averaged = fit(ModelChoice.GRAPHSIM, prepared, ema, progress=False)
    zero = fit(ModelChoice.GRAPHSIM, prepared, dataclasses.replace(ema, ema_decay=0.0), progress=False)
    sp, sa, sz = (r.torch_model.state_dict() for r in (plain, averaged, zero))
    assert all(torch.equal(sp[k], sz[k]) for k in sp)  # the average of one step is that step
    assert any(not torch.equal(sp[k], sa[k]) for k in sp)
    assert not averaged.torch_model.training
    assert averaged.result.history[0].val is not None  # validated on the kept (averaged) network
    with pytest.raises(GraphsimInputError, match=r"'ema_decay' must lie in \[0, 1\), got 1.0"):
        TrainConfig(ema_decay=1.0)


def test_class_weights_balance_the_classes():
    labels = np.array([1, 0, 0, 0], dtype=np.float32)
    w_neg, w_pos = class_weights(labels, True)
    assert (w_neg, w_pos) == pytest.approx((4 / 6, 2.0))
    assert w_pos * 1 == pytest.approx(w_neg * 3)  # equal total weight per class
    assert class_weights(labels, False) == (1.0, 1.0)


def test_training_is_deterministic(prepared):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tuned"], epochs=1, batch_size=16)
    a = fit(ModelChoice.GRAPHSIM, prepared, cfg, progress=False)
    b = fit(ModelChoice.GRAPHSIM, prepared, cfg, progress=False)
    sa, sb = a.torch_model.state_dict(), b.torch_model.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    c = fit(ModelChoice.GRAPHSIM, prepared, dataclasses.replace(cfg, seed=1), progress=False)
    assert any(not torch.equal(sa[k], c.torch_model.state_dict()[k]) for k in sa)
    init = fit(ModelChoice.GRAPHSIM, prepared, dataclasses.replace(cfg, learning_rate=1e-12), progress=False)
    assert any(not torch.allclose(sa[k], init.torch_model.state_dict()[k]) for k in sa)  # training moved weights
    assert len(a.result.history) == 1 and np.isfinite(a.result.history[0].loss)
    assert a.result.history[0].val is not None  # shown on the test split: no val split here


def test_tuned_training_learns_the_synthetic_task(prepared):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tuned"], epochs=4)
    model = fit(ModelChoice.SF_GRU, prepared, cfg, progress=False)
    test = prepared.get(Split.TEST)
    probs = model.predict(test)
    assert probs.shape == (len(test),)
    # crossing pedestrians walk towards the road, the others along it: separable from dynamics
    from sklearn.metrics import roc_auc_score

    assert roc_auc_score(test.labels, probs) > 0.9


def test_logreg_floor(prepared):
    model = fit(ModelChoice.LOGREG, prepared, TRAIN_CONFIGS["paper"], progress=False)
    test = prepared.get(Split.TEST)
    probs = model.predict(test)
    assert ((probs >= 0) & (probs <= 1)).all()
    assert ((probs >= 0.5) == (test.labels > 0.5)).mean() > 0.9


@pytest.mark.parametrize("order", list(BatchOrder))
def test_epoch_batches_cover_every_window_once_and_are_seeded(order):
    counts = np.random.default_rng(1).integers(2, 50, size=1000)
    batches = epoch_batches(counts, 16, order, 5, np.random.default_rng(7))
    assert sorted(np.concatenate(batches).tolist()) == list(range(1000))
    assert all(1 <= len(b) <= 16 for b in batches) and sum(len(b) == 16 for b in batches) >= len(batches) - 13
    again = epoch_batches(counts, 16, order, 5, np.random.default_rng(7))
    assert all(np.array_equal(a, b) for a, b in zip(batches, again, strict=True))
    other = epoch_batches(counts, 16, order, 5, np.random.default_rng(8))
    assert not all(np.array_equal(a, b) for a, b in zip(batches, other, strict=False))


def test_shuffle_order_is_a_permutation_cut_into_batches():
    counts = np.arange(100)
    batches = epoch_batches(counts, 16, BatchOrder.SHUFFLE, 5, np.random.default_rng(3))
    assert np.array_equal(np.concatenate(batches), np.random.default_rng(3).permutation(100))


def test_bucketed_batches_pad_less():
    counts = np.random.default_rng(2).integers(2, 50, size=4000)
    padded = {
        order: np.mean([counts[b].max() for b in epoch_batches(counts, 16, order, 50, np.random.default_rng(0))])
        for order in BatchOrder
    }
    assert padded[BatchOrder.BUCKETED] < 0.7 * padded[BatchOrder.SHUFFLE]


def test_predict_does_not_depend_on_batching(prepared):
    cfg = dataclasses.replace(TRAIN_CONFIGS["tuned"], epochs=1)
    model = fit(ModelChoice.GRAPHSIM, prepared, cfg, progress=False).torch_model
    test = prepared.get(Split.TEST)
    one_by_one = np.concatenate(
        [model(**to_tensors(test.batch([i]))).detach().double().numpy() for i in range(len(test))]
    )
    assert np.allclose(predict(model, test, batch_size=7), one_by_one, atol=1e-6)


def test_train_model_refuses_an_augmentation_without_its_function_and_a_function_without_one(prepared):
    train = prepared.get(Split.TRAIN)
    mirror = dataclasses.replace(TRAIN_CONFIGS["tuned"], augmentation=Augmentation.MIRROR)
    with pytest.raises(ValueError, match="augmentation 'mirror' needs its augment function"):
        train_model(lambda: None, None, train, None, mirror, progress=False)
    with pytest.raises(ValueError, match="augmentation 'none' needs its augment function, and only it"):
        train_model(lambda: None, None, train, None, TRAIN_CONFIGS["tuned"], progress=False, augment=lambda b, r: b)
