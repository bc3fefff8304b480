import pytest
import torch

from tests.train.synth import write_dataset


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def synth_data(tmp_path_factory):
    return write_dataset(tmp_path_factory.mktemp("synth") / "data", num_logs=3, num_pedestrians=6, seed=0)
