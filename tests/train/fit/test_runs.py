import dataclasses

import numpy as np
import torch

from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.train.fit.runs import FittedModel
from graphsim.train.models.choice import ModelChoice
from graphsim.train.models.logreg import LogisticModel


def _logreg(coef: list[float]) -> FittedModel:
    model = LogisticModel(np.array(coef), 0.1, np.zeros(len(coef)), np.ones(len(coef)), PreprocessConfig())
    return FittedModel(ModelChoice.LOGREG, PreprocessConfig(), 0.5, logreg=model)


def test_weights_digest_identifies_the_weights_not_the_config():
    a, same = _logreg([1.0, 2.0]), _logreg([1.0, 2.0])
    assert a.weights_digest() == same.weights_digest()
    assert a.weights_digest() != _logreg([1.0, 2.0000001]).weights_digest()
    other_threshold = dataclasses.replace(a, threshold=0.3)
    assert other_threshold.weights_digest() == a.weights_digest()


def test_weights_digest_of_a_torch_model_follows_its_state_dict():
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 1)
    fitted = FittedModel(ModelChoice.GRAPHSIM, PreprocessConfig(), 0.5, torch_model=net)
    before = fitted.weights_digest()
    assert fitted.weights_digest() == before
    with torch.no_grad():
        net.bias += 1e-6
    assert fitted.weights_digest() != before
