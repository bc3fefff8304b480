"""Training loop: class-weighted binary cross-entropy, Adam, seeded and deterministic on CPU.

The paper (Section V-A) trains with Adam, lr 2e-6, batch 16, 10 epochs, classes weighted by
the positive / negative ratio: that is the ``paper`` config. ``tuned`` is ours, measured on
the simulated benchmark (``git show a54f9b9:docs/history/results-2026-12.md``). Class weights are the "balanced" ones,
w_c = S / (2 · S_c) over the S training windows, so both classes carry equal total weight.
No early stopping or checkpoint selection: the run keeps the last epoch (or, with
``weight_averaging: ema``, the moving average of its weights up to it), and the validation
metrics on the progress bar are for watching only.

Batches are padded to their largest node count. :class:`BatchOrder` ``BUCKETED`` groups windows
of similar size into the same batch (half the padding, ~25 % cheaper steps), but with the
`paper` config on sim-default it lowered the validation metrics (ROC-AUC 0.718 vs 0.761, one
seed; ``git show a54f9b9:docs/history/benchmarks-2026-12.md``), so the default stays ``SHUFFLE``,
the uniformly random batches the published numbers were trained with.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphsim.runtime.common.configio import check_above, check_at_least, load_config
from graphsim.runtime.common.errors import GraphsimInputError, require_extra
from graphsim.runtime.preprocessing.inputs import GraphInputs
from graphsim.train.data.windows import WindowSet
from graphsim.train.eval.metrics import BinaryMetrics, binary_metrics
from graphsim.train.eval.threshold import ThresholdRule
from graphsim.train.fit.augment import Augment, Augmentation
from graphsim.train.fit.averaging import WeightAveraging, ema_decay_at, update_average_
from graphsim.train.fit.calibration import Calibration

require_extra("torch", "train")
import torch  # noqa: E402
from tqdm import tqdm  # noqa: E402


class LrSchedule(enum.Enum):
    """How the learning rate moves over the run's steps (:func:`lr_factor`)."""

    CONSTANT = "constant"  # ``learning_rate`` throughout (the paper's Adam)
    COSINE = "cosine"  # half a cosine from ``learning_rate`` down to 0 at the last step


def lr_factor(schedule: LrSchedule, step: int, total_steps: int) -> float:
    """Multiplier on the learning rate at 0-based ``step`` of ``total_steps``."""
    if schedule is LrSchedule.CONSTANT:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * step / total_steps))


class BatchOrder(enum.Enum):
    """How an epoch's windows are cut into batches (:func:`epoch_batches`)."""

    SHUFFLE = "shuffle"  # a uniformly random permutation cut into consecutive batches
    BUCKETED = "bucketed"  # shuffled, sorted by node count within chunks of batches, batch order shuffled


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings.

    Attributes:
        learning_rate: Adam learning rate.
        batch_size: Windows per step.
        epochs: Passes over the training windows.
        weight_decay: Adam (L2) weight decay.
        class_weighting: Balanced class weights in the BCE (the paper weights its classes).
        grad_clip_norm: Clip the gradient's global norm to this (0 = no clipping).
        seed: Seeds the weights' initialisation and the batch order.
        num_threads: torch intra-op threads (fixed so results do not depend on the machine).
        threshold: ``crossing = probability >= threshold`` with ``ThresholdRule.FIXED``.
        augmentation: Training-time augmentation (``graphsim.train.fit.augment``; rotation and
            mirror images need ``RelativeXY.SIGNED`` and target-relative dynamics).
        threshold_rule: How the exported threshold is chosen (``graphsim.train.eval.threshold``); a
            validation rule falls back to ``threshold`` when the data has no validation split.
        calibration: Post-hoc map of the logit fitted on the validation split after training
            (``graphsim.train.fit.calibration``), before the threshold is chosen on the calibrated
            probabilities; ``none`` without a validation split.
        eval_batch_size: Windows per forward pass when predicting.
        batch_order: How each epoch's windows are grouped into batches.
        bucket_batches: With ``BUCKETED``, batches per sorting chunk (more: less padding, less
            mixing of scene sizes within a chunk's batches).
        lr_schedule: The learning rate over the steps; ``cosine`` (beyond the paper) ends the run
            at a small step, so the kept last-epoch weights are not one noisy Adam step of many.
        distill_from: Teacher run folders (``graphsim.train.fit.distill``, beyond the paper): the
            training target becomes ``(1 - distill_weight) · y + distill_weight · p_teachers``.
        distill_weight: The teachers' share of the target, in [0, 1].
        weight_averaging: Which weights the run keeps (``graphsim.train.fit.averaging``): the last
            step's, or (beyond the paper) their exponential moving average over the steps.
        ema_decay: The moving average's decay per step, in [0, 1), after its warm-up.
    """

    learning_rate: float = 2e-6
    batch_size: int = 16
    epochs: int = 10
    weight_decay: float = 0.0
    class_weighting: bool = True
    grad_clip_norm: float = 0.0
    seed: int = 0
    num_threads: int = 1
    threshold: float = 0.5
    threshold_rule: ThresholdRule = ThresholdRule.FIXED
    calibration: Calibration = Calibration.NONE
    augmentation: Augmentation = Augmentation.NONE
    eval_batch_size: int = 256
    batch_order: BatchOrder = BatchOrder.SHUFFLE
    bucket_batches: int = 50
    lr_schedule: LrSchedule = LrSchedule.CONSTANT
    distill_from: tuple[str, ...] = ()
    distill_weight: float = 0.5
    weight_averaging: WeightAveraging = WeightAveraging.NONE
    ema_decay: float = 0.999

    def __post_init__(self) -> None:
        check_above(self, ("learning_rate",), 0, "train config")
        counts = ("batch_size", "epochs", "num_threads", "eval_batch_size", "bucket_batches")
        check_at_least(self, counts, 1, "train config")
        if self.weight_decay < 0 or self.grad_clip_norm < 0:
            raise GraphsimInputError("train config 'weight_decay' and 'grad_clip_norm' must be >= 0")
        if not 0.0 <= self.distill_weight <= 1.0:
            raise GraphsimInputError(f"train config 'distill_weight' must lie in [0, 1], got {self.distill_weight}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise GraphsimInputError(f"train config 'ema_decay' must lie in [0, 1), got {self.ema_decay}")
        if not 0.0 < self.threshold < 1.0:
            raise GraphsimInputError(f"train config 'threshold' must lie in (0, 1), got {self.threshold}")


TRAIN_CONFIGS: dict[str, TrainConfig] = {
    # Section V-A of the paper.
    "paper": TrainConfig(learning_rate=2e-6, batch_size=16, epochs=10),
    # Ours (git show a54f9b9:docs/history/results-2026-12.md): chosen on sim-small, where the paper's lr
    # barely moves the weights (1 epoch: test AUC (thr.) 0.59 vs 0.74). On the grid benchmark with the literal
    # global dynamics it overfits and does not beat `paper`; with target-relative dynamics it trains the shipped
    # models.
    # After training, Platt scaling on the validation split undoes the class weighting's shift of the
    # logit (docs/training.md "Calibration"), and the threshold is the balanced operating point of the
    # validation split (the class-weighted loss's 0.5 has no meaning at another base rate).
    "tuned": TrainConfig(
        learning_rate=1e-3,
        batch_size=32,
        epochs=3,
        weight_decay=1e-5,
        grad_clip_norm=1.0,
        threshold_rule=ThresholdRule.VAL_MIN_PRECISION_RECALL,
        calibration=Calibration.LOGISTIC,
    ),
}


def resolve_train_config(name_or_path: str) -> TrainConfig:
    """A named config of :data:`TRAIN_CONFIGS` or a JSON / YAML file of TrainConfig fields."""
    if name_or_path in TRAIN_CONFIGS:
        return TRAIN_CONFIGS[name_or_path]
    if name_or_path.endswith((".json", ".yaml", ".yml")):
        return load_config(TrainConfig, name_or_path)
    raise GraphsimInputError(
        f"unknown train config '{name_or_path}': use one of {', '.join(TRAIN_CONFIGS)} or a .json/.yaml file"
    )


def seed_everything(seed: int, num_threads: int) -> None:
    """Seed python, numpy and torch and make torch deterministic with a fixed thread count."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    torch.set_num_threads(num_threads)
    torch.use_deterministic_algorithms(True)
    # Deterministic mode also NaN-fills every new tensor (a guard against kernels that read memory
    # they did not write); our kernels write all of theirs, and the fill was ~10 % of a step.
    torch.utils.deterministic.fill_uninitialized_memory = False


def to_tensors(inputs: GraphInputs) -> dict[str, torch.Tensor]:
    """The model's inputs as float32 tensors keyed by ONNX input name."""
    return {name: torch.from_numpy(np.ascontiguousarray(arr)) for name, arr in inputs.feeds().items()}


def class_weights(labels: np.ndarray, enabled: bool) -> tuple[float, float]:
    """(negative, positive) weights: S / (2 · S_c), or (1, 1) when disabled or a class is missing."""
    s = labels.size
    pos = float(labels.sum())
    neg = s - pos
    if not enabled or pos == 0 or neg == 0:
        return 1.0, 1.0
    return s / (2.0 * neg), s / (2.0 * pos)


def epoch_batches(
    node_counts: np.ndarray, batch_size: int, order: BatchOrder, bucket_batches: int, rng: np.random.Generator
) -> list[np.ndarray]:
    """One epoch's batches of window indices; every window appears exactly once.

    ``SHUFFLE`` cuts a random permutation into consecutive batches. ``BUCKETED`` takes the same
    kind of permutation, stable-sorts each chunk of ``bucket_batches · batch_size`` windows by
    node count, cuts the chunks into batches and shuffles the order of all batches: each batch
    holds windows of similar size (batches are padded to their largest window, and the
    all-node st-gcn layer costs O(N²) per frame), while which windows share a chunk, and the
    order in which batches are seen, stay random and seeded.

    Args:
        node_counts: (W,) node count of each window.
        batch_size: Windows per batch (the last batch may be smaller).
        order: How to group the windows.
        bucket_batches: Batches per sorting chunk (``BUCKETED`` only).
        rng: Source of the epoch's randomness (advanced by the call).

    Returns:
        Index arrays, in the order to train on.
    """
    perm = rng.permutation(len(node_counts))
    if order is BatchOrder.SHUFFLE:
        return [perm[s : s + batch_size] for s in range(0, len(perm), batch_size)]
    chunk = batch_size * bucket_batches
    batches = []
    for s in range(0, len(perm), chunk):
        part = perm[s : s + chunk]
        part = part[np.argsort(node_counts[part], kind="stable")]
        batches.extend(part[b : b + batch_size] for b in range(0, len(part), batch_size))
    return [batches[i] for i in rng.permutation(len(batches))]


def predict(model: torch.nn.Module, windows: WindowSet, batch_size: int = 256) -> np.ndarray:
    """(W,) crossing probabilities of every window, in storage order.

    Windows are batched in order of node count so that little padding is computed; in eval
    mode a window's output does not depend on the other windows of its batch (up to float
    rounding), so this changes only the cost.
    """
    return _predict(model, windows, batch_size, model)


def predict_logits(model: torch.nn.Module, windows: WindowSet, batch_size: int = 256) -> np.ndarray:
    """(W,) pre-sigmoid scores ``model.logits`` of every window, in storage order (as :func:`predict`)."""
    return _predict(model, windows, batch_size, model.logits)


def _predict(model: torch.nn.Module, windows: WindowSet, batch_size: int, fn: Callable) -> np.ndarray:
    model.eval()
    out = np.empty(len(windows), dtype=np.float64)
    with torch.no_grad():
        for idx, batch in windows.iter_batches(batch_size, by_node_count=True):
            out[idx] = fn(**to_tensors(batch)).double().numpy()
    return out


@dataclass(frozen=True)
class EpochRecord:
    """One epoch of training.

    Attributes:
        epoch: 1-based epoch number.
        loss: Mean weighted BCE over the epoch's batches.
        val: Validation metrics (None without a validation set).
        wall_s: Wall time of the epoch (training and validation), s.
    """

    epoch: int
    loss: float
    val: BinaryMetrics | None
    wall_s: float


@dataclass
class TrainResult:
    """A trained model and how it got there.

    Attributes:
        model: The model after the last epoch (with ``WeightAveraging.EMA`` the averaged one), in eval mode.
        history: One record per epoch.
        train_windows: Training windows seen per epoch.
        train_wall_s: Wall time of all optimisation steps (validation excluded), s.
    """

    model: torch.nn.Module
    history: list[EpochRecord] = field(default_factory=list)
    train_windows: int = 0
    train_wall_s: float = 0.0

    @property
    def windows_per_s(self) -> float:
        """Training throughput over all epochs."""
        total = self.train_windows * len(self.history)
        return total / self.train_wall_s if self.train_wall_s > 0 else math.nan


def train_model(
    model_factory: Callable[[], torch.nn.Module],
    fit_normalization: Callable[[torch.nn.Module, list[dict[str, np.ndarray]]], None] | None,
    train: WindowSet,
    val: WindowSet | None,
    config: TrainConfig,
    progress: bool = True,
    val_name: str = "val",
    soft_targets: np.ndarray | None = None,
    augment: Augment | None = None,
) -> TrainResult:
    """Train a model built by ``model_factory`` (called after seeding).

    Args:
        model_factory: Builds the untrained model; must expose ``logits(**inputs)``.
        fit_normalization: Fits the model's input normalisation, once, on the training windows'
            dynamics (``ped_dynamics`` and ``ego_dynamics`` arrays in chunks of ``eval_batch_size``).
        train: Training windows.
        val: Windows whose metrics are shown after each epoch (never used for selection).
        config: Optimisation settings.
        progress: Show the tqdm bar (loss and validation metrics in its postfix).
        val_name: Label of the validation metrics on the bar.
        soft_targets: (W,) teacher probabilities of the training windows, mixed into the labels by
            ``config.distill_weight`` (None: the labels alone).
        augment: The per-batch augmentation ``config.augmentation`` names, built for the windows'
            preprocessing (``graphsim.train.fit.augment.augmenter``); None exactly when it is ``none``.

    Returns:
        The model after the last epoch, or the average of its weights (``config.weight_averaging``).
    """
    deterministic, threads = torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()
    fill = torch.utils.deterministic.fill_uninitialized_memory
    try:
        return _train_seeded(
            model_factory, fit_normalization, train, val, config, progress, val_name, soft_targets, augment
        )
    finally:
        # the process-wide torch settings go back to what the caller had
        torch.use_deterministic_algorithms(deterministic)
        torch.utils.deterministic.fill_uninitialized_memory = fill
        torch.set_num_threads(threads)


def _train_seeded(
    model_factory: Callable[[], torch.nn.Module],
    fit_normalization: Callable[[torch.nn.Module, list[dict[str, np.ndarray]]], None] | None,
    train: WindowSet,
    val: WindowSet | None,
    config: TrainConfig,
    progress: bool,
    val_name: str,
    soft_targets: np.ndarray | None,
    augment: Augment | None,
) -> TrainResult:
    if len(train) == 0:
        raise GraphsimInputError("no training windows")
    if (augment is None) != (config.augmentation is Augmentation.NONE):
        raise ValueError(
            f"train config augmentation '{config.augmentation.value}' needs its augment function, and only it"
        )
    if soft_targets is not None and soft_targets.shape != (len(train),):
        raise GraphsimInputError(f"soft_targets must have shape ({len(train)},), got {soft_targets.shape}")
    seed_everything(config.seed, config.num_threads)
    model = model_factory()
    if fit_normalization is not None:
        # only the dynamics are needed: no padded node tensors for the whole training split
        step = config.eval_batch_size
        dynamics = [
            {"ped_dynamics": train.ped_dynamics[s : s + step], "ego_dynamics": train.ego_dynamics[s : s + step]}
            for s in range(0, len(train), step)
        ]
        fit_normalization(model, dynamics)
    # the network the run keeps: the trained one, or its running average (validated and returned)
    kept = copy.deepcopy(model) if config.weight_averaging is WeightAveraging.EMA else model
    # fused: Adam's update in one vectorised kernel per parameter (~5x cheaper than the default
    # per-parameter loop on CPU); the same update up to float rounding
    # (git show a54f9b9:docs/history/benchmarks-2026-12.md)
    optimizer = torch.optim.Adam(
        model.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay, fused=True
    )
    w_neg, w_pos = class_weights(train.labels, config.class_weighting)
    rng = np.random.default_rng(config.seed)
    augment_rng = np.random.default_rng([config.seed, 1])  # its own stream: the batch order stays the seed's
    n_batches = math.ceil(len(train) / config.batch_size)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: lr_factor(config.lr_schedule, step, n_batches * config.epochs)
    )
    node_counts = train.node_counts
    result = TrainResult(model=kept, train_windows=len(train))
    steps_done = 0
    bar = tqdm(total=n_batches * config.epochs, desc="train", unit="batch", disable=not progress)
    postfix: dict[str, Any] = {}
    for epoch in range(1, config.epochs + 1):
        start = time.perf_counter()
        model.train()
        batches = epoch_batches(node_counts, config.batch_size, config.batch_order, config.bucket_batches, rng)
        loss_sum = 0.0
        for b, idx in enumerate(batches):
            y = torch.from_numpy(train.labels[idx].astype(np.float32))
            weight = torch.where(y > 0.5, torch.tensor(w_pos), torch.tensor(w_neg)).float()
            if soft_targets is not None:  # BCE is linear in its target: the mixed loss in one term
                y = (1.0 - config.distill_weight) * y + config.distill_weight * torch.from_numpy(soft_targets[idx])
            batch = train.batch(idx)
            if augment is not None:
                batch = augment(batch, augment_rng)
            logits = model.logits(**to_tensors(batch))
            loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, y, weight=weight)
            optimizer.zero_grad()
            loss.backward()
            if config.grad_clip_norm > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip_norm)
            optimizer.step()
            scheduler.step()
            if kept is not model:
                update_average_(kept, model, ema_decay_at(config.ema_decay, steps_done))
            steps_done += 1
            loss_sum += float(loss.detach())
            postfix["epoch"] = epoch
            postfix["loss"] = f"{loss_sum / (b + 1):.4f}"
            bar.set_postfix(postfix, refresh=False)
            bar.update(1)
        result.train_wall_s += time.perf_counter() - start
        val_metrics = None
        if val is not None and len(val) > 0:
            val_metrics = binary_metrics(val.labels, predict(kept, val, config.eval_batch_size), config.threshold)
            postfix[f"{val_name}_acc"] = f"{val_metrics.accuracy:.3f}"
            postfix[f"{val_name}_auc_thr"] = f"{val_metrics.auc_thresholded:.3f}"
            postfix[f"{val_name}_f1"] = f"{val_metrics.f1:.3f}"
            bar.set_postfix(postfix)
        result.history.append(EpochRecord(epoch, loss_sum / len(batches), val_metrics, time.perf_counter() - start))
    bar.close()
    kept.eval()
    return result


def history_to_json(history: list[EpochRecord]) -> list[dict[str, Any]]:
    """Plain values for ``history.json``."""
    return [
        {
            "epoch": r.epoch,
            "loss": r.loss,
            "val": None if r.val is None else r.val.to_json_dict(),
            "wall_s": r.wall_s,
        }
        for r in history
    ]


def with_seed(config: TrainConfig, seed: int) -> TrainConfig:
    """``config`` with another seed."""
    return dataclasses.replace(config, seed=seed)
