import numpy as np
import pytest

from graphsim.runtime.common.ragged import repeat_arange


@pytest.mark.parametrize(
    ("counts", "item", "k"),
    [
        ([2, 0, 3], [0, 0, 2, 2, 2], [0, 1, 0, 1, 2]),
        ([0, 0], [], []),
        ([1], [0], [0]),
    ],
    ids=["with-empty-group", "all-empty", "single"],
)
def test_repeat_arange(counts, item, k):
    got_item, got_k = repeat_arange(np.asarray(counts, dtype=np.int64))
    np.testing.assert_array_equal(got_item, item)
    np.testing.assert_array_equal(got_k, k)
