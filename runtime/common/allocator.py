"""Allocator tuning for processes that allocate and free the same large arrays over and over.

Preprocessing allocates its outputs and temporaries afresh for every window (a few MB at 50 targets)
and frees them a window later. glibc's malloc maps arrays above its mmap threshold straight from the
OS and returns the free top of its heap once it exceeds the trim threshold; both thresholds adapt
to the sizes seen, but in a loop of such windows large arrays keep being mapped afresh, and every
window pays a page fault per 4 KiB page it touches: 630 per window at (50 targets, 300 objects) in
the preprocessing bench, ≈ 0.9 ms of its 5 ms. Fixing the mmap threshold at glibc's own upper bound
for the adaptive one (32 MiB) and trimming only beyond 64 MiB of free heap removes those faults; the
cost is up to that much freed memory the process keeps.

The CLIs (``graphsim``, ``graphsim-stream``) call :func:`keep_heap_memory` at start-up; a program
that embeds the runtime may call it too. Other C libraries (musl, macOS) are left alone.
"""

from __future__ import annotations

import ctypes

from graphsim.runtime.common.errors import GraphsimInputError

# glibc <malloc.h>
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
DEFAULT_TRIM_THRESHOLD_BYTES = 64 * 1024 * 1024
DEFAULT_MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024  # glibc's DEFAULT_MMAP_THRESHOLD_MAX on 64-bit
_INT_MAX = 2**31 - 1


def keep_heap_memory(
    trim_threshold_bytes: int = DEFAULT_TRIM_THRESHOLD_BYTES,
    mmap_threshold_bytes: int = DEFAULT_MMAP_THRESHOLD_BYTES,
) -> bool:
    """Ask glibc malloc to serve arrays below ``mmap_threshold_bytes`` from its heap and to return
    free heap memory to the OS only beyond ``trim_threshold_bytes``.

    Args:
        trim_threshold_bytes: Free memory at the top of the heap kept before trimming, 0 to 2^31 - 1.
        mmap_threshold_bytes: Allocations at least this large are mapped directly, 0 to 2^25.

    Returns:
        Whether the C library took both settings (False where it is not glibc).

    Raises:
        GraphsimInputError: A threshold out of range.
    """
    if not 0 <= trim_threshold_bytes <= _INT_MAX:
        raise GraphsimInputError(f"trim threshold must be 0..{_INT_MAX} bytes, got {trim_threshold_bytes}")
    if not 0 <= mmap_threshold_bytes <= DEFAULT_MMAP_THRESHOLD_BYTES:
        raise GraphsimInputError(
            f"mmap threshold must be 0..{DEFAULT_MMAP_THRESHOLD_BYTES} bytes, got {mmap_threshold_bytes}"
        )
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, mmap_threshold_bytes) == 1 and mallopt(M_TRIM_THRESHOLD, trim_threshold_bytes) == 1
