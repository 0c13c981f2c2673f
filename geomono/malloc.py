"""glibc's malloc set up for per-frame work: large freed blocks stay in the process.

Every frame allocates the same large temporaries again: the detector's activations (several MB each with
the flip test), decoded, rectified and resized images. glibc serves a block above its mmap threshold
(128 KiB at the start, raised adaptively to the largest block freed so far, at most 32 MiB) with a
fresh ``mmap``, and hands the free memory at the top of a heap back to the system once more than its
trim threshold (twice the mmap threshold) lies there. Either way the next frame writes to pages the
process no longer has: one page fault per 4 KiB page. :func:`keep_freed_memory` raises both thresholds
for the process (``mallopt``), so such blocks come from the heap and stay there when freed.

Measured on the 2-core AMD EPYC VM (``bench/page_faults.py``: processes alternating with
``GEOMONO_KEEP_FREED_MEMORY=0``; BENCHMARKS.md): without it the shipped detector took 2400-5000 page
faults and 84.5 ms a KITTI frame with the flip test (``geomono detect``'s default), 130-2200 faults and
57.9 ms with one pass; with it under 20 faults, 67.4 and 49.7 ms. The fast estimator, whose one large
array is a reused buffer, gains nothing measurable (25.3 ms with it against 24.0 without in one run, 21.1
against 22.1 over 8 pairs in another; faster in two of four runs). Peak memory is the same within 10 MB.

``geomono``'s command line calls it at the start, and so do the benchmarks that time it. Set
``GEOMONO_KEEP_FREED_MEMORY=0`` to leave malloc as it is. Elsewhere than with glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import os
import platform

# Blocks below this come from the heap, not from mmap: the ceiling of glibc's own adaptive threshold on
# 64-bit builds (the detector's activations with the flip test are several MB each).
MMAP_THRESHOLD_BYTES = 32 << 20
# Free memory at the top of the heap is handed back only beyond this.
TRIM_THRESHOLD_BYTES = 256 << 20

_M_TRIM_THRESHOLD = -1  # glibc's malloc.h
_M_MMAP_THRESHOLD = -3
ENV = "GEOMONO_KEEP_FREED_MEMORY"

_applied: bool | None = None


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process; True where they were set.

    Idempotent (the first call decides). False where the C library is not glibc, where ``mallopt``
    refuses the values, or where ``GEOMONO_KEEP_FREED_MEMORY=0``.
    """
    global _applied
    if _applied is None:
        _applied = _apply()
    return _applied


def _apply() -> bool:
    if os.environ.get(ENV, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    # mallopt returns 1 on success. Setting either threshold also stops glibc's adaptive adjustment.
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) & bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )
