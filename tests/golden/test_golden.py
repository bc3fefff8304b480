"""Preprocessing output equals the stored golden cases (``make_golden.py`` says how they are made).

Integer outputs (targets, node columns) must match exactly. Float outputs are float32 casts of
float64 arithmetic; the only operations whose last bit may differ between CPUs are numpy's
transcendental kernels (cos / sin / arctan2 have per-ISA SIMD versions, within a few float64
ulps), which move a float32 result by at most one of its ulps (~6e-8 relative). rtol = atol =
1e-6 (~16 float32 ulps) therefore holds on every ISA while catching any real change.
"""

import numpy as np
import pytest

from tests.golden.make_golden import GOLDEN, configs, prepare_all

FLOAT_TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def golden():
    with np.load(GOLDEN) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def current():
    return prepare_all()


def test_golden_cases_cover_every_enum_option_and_real_graphs(golden):
    names = {key.split("|")[1] for key in golden}
    assert names == {name for name, _ in configs()}
    for key, targets in golden.items():
        if key.endswith("|targets"):
            assert targets.size >= 1, key
            mask = golden[key.replace("|targets", "|node_mask")]
            assert mask.sum(axis=1).max() > 2, f"{key}: a golden case should have neighbours"


def test_preprocessing_equals_the_golden_cases(golden, current):
    assert current.keys() == golden.keys()
    for key, expected in golden.items():
        got = current[key]
        assert got.shape == expected.shape, key
        if expected.dtype.kind == "f":
            np.testing.assert_allclose(got, expected, rtol=FLOAT_TOLERANCE, atol=FLOAT_TOLERANCE, err_msg=key)
        else:
            np.testing.assert_array_equal(got, expected, err_msg=key)
