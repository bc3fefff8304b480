import platform
import subprocess
import sys

import pytest

from graphsim.runtime.common.allocator import keep_heap_memory
from graphsim.runtime.common.errors import GraphsimInputError

# Preprocessing as the bench runs it at (50 targets, 300 objects): each window's inputs are kept
# until the next window is prepared. Page faults are counted after 10 warm-up windows.
_LOOP = """
import resource, sys
from graphsim.runtime.common.allocator import keep_heap_memory
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.tools.bench.preprocess_bench import scene_windows
from graphsim.tools.bench.scenes import grid_lane_map
windows = scene_windows(50, 300, 40, 5)
pre = Preprocessor(grid_lane_map())
tuned = sys.argv[1] == "1" and keep_heap_memory()
held = None
for i, window in enumerate(windows):
    if i == 10:
        start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    held = pre.prepare(window)
print(int(tuned), (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start) / (len(windows) - 10))
"""


def _faults_per_window(tune: bool) -> tuple[bool, float]:
    out = subprocess.run(
        [sys.executable, "-c", _LOOP, "1" if tune else "0"], capture_output=True, text=True, check=True
    )
    tuned, faults = out.stdout.split()
    return tuned == "1", float(faults)


def test_tuned_heap_prepares_windows_without_page_faults():
    tuned, faults = _faults_per_window(tune=True)
    if platform.libc_ver()[0] != "glibc":
        assert not tuned  # mallopt is glibc's; elsewhere nothing is changed
        return
    assert tuned
    # untuned, glibc maps part of every window's 5 MB of arrays afresh: hundreds of faults per window
    assert faults < 50
    assert faults <= _faults_per_window(tune=False)[1]


@pytest.mark.parametrize(
    ("trim", "mmap"),
    [(-1, 0), (0, -1), (0, 2**25 + 1)],
    ids=["negative-trim", "negative-mmap", "mmap-above-glibc-max"],
)
def test_out_of_range_thresholds_are_refused(trim, mmap):
    with pytest.raises(GraphsimInputError, match="threshold"):
        keep_heap_memory(trim, mmap)
