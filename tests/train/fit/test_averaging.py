import numpy as np
import pytest
import torch

from graphsim.train.fit.averaging import ema_decay_at, update_average_


def test_decay_ramps_up_to_its_ceiling():
    assert ema_decay_at(0.999, 0) == pytest.approx(0.1)
    assert ema_decay_at(0.999, 90) == pytest.approx(0.91)
    assert ema_decay_at(0.999, 10_000) == 0.999
    assert ema_decay_at(0.0, 5) == 0.0
    # the ceiling 0.999 is reached at step 8,990 (docs): a 3-epoch run of ~2,800 steps never leaves the ramp
    assert ema_decay_at(0.999, 8_989) < 0.999 == ema_decay_at(0.999, 8_990)
    assert ema_decay_at(0.999, 2_800) == ema_decay_at(0.9995, 2_800)


def _reference_average(initial: np.ndarray, steps: list[np.ndarray], decay: float) -> np.ndarray:
    """The average written out: each step's weights times its share, the initial weights' share last."""
    shares = [
        (1 - ema_decay_at(decay, t)) * np.prod([ema_decay_at(decay, u) for u in range(t + 1, len(steps))])
        for t in range(len(steps))
    ]
    initial_share = np.prod([ema_decay_at(decay, u) for u in range(len(steps))])
    return initial_share * initial + sum(s * w for s, w in zip(shares, steps, strict=True))


def test_running_average_equals_the_written_out_sum_and_copies_counters():
    rng = np.random.default_rng(0)
    current, averaged = torch.nn.BatchNorm1d(3), torch.nn.BatchNorm1d(3)
    initial = rng.normal(size=3)
    with torch.no_grad():
        averaged.weight.copy_(torch.from_numpy(initial))
    steps = [rng.normal(size=3) for _ in range(30)]
    for t, w in enumerate(steps):
        with torch.no_grad():
            current.weight.copy_(torch.from_numpy(w))
            current.running_mean.fill_(float(t))
        current.num_batches_tracked.fill_(t + 1)
        update_average_(averaged, current, ema_decay_at(0.9, t))
    want = _reference_average(initial, steps, 0.9)
    np.testing.assert_allclose(averaged.weight.detach().numpy(), want, rtol=1e-5, atol=1e-5)
    assert 0 < float(averaged.running_mean[0]) < 29  # buffers are averaged too
    assert int(averaged.num_batches_tracked) == 30
