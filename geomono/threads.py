"""numpy's BLAS thread pool, kept out of the way of OpenCV's and torch's.

OpenCV (line detection, remapping), torch (the detector, OpenMP and MKL) and numpy's OpenBLAS each
keep a pool of one thread per core, and OpenBLAS's threads keep spinning for a while after a call
returns. On a machine with few cores the pools then take the cores from each other. The classical
estimator's matrix products are small (the RANSAC scoring's ``(3B, 3) @ (3, 2N)``), so it runs them
on one thread (:func:`single_threaded_blas`, via threadpoolctl), which removes the contention. On the
2-core AMD EPYC VM the detector right after the fast estimator took 91 ms a frame instead of 153 (89
with no estimator before it), and ``geomono run --detect --fast`` ran at 9.5-10.1 instead of 6.0-6.1
fps; the estimator alone gains up to a tenth (``bench/blas_threads.py``, BENCHMARKS.md).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy  # noqa: F401  (loads numpy's BLAS: threadpoolctl only finds libraries already loaded)

_blas = None  # threadpoolctl's controller of the BLAS libraries loaded at the first use (numpy's); False: none
_lock = threading.Lock()
_depth = 0  # blocks inside single_threaded_blas, all threads together
_limiter = None  # the outermost block's limiter, which restores the counts when the last block ends


def _blas_controller():
    global _blas
    if _blas is None:
        try:
            from threadpoolctl import ThreadpoolController

            ctrl = ThreadpoolController().select(user_api="blas")
            _blas = ctrl if ctrl.lib_controllers else False
        except Exception:  # no threadpoolctl, or a BLAS it cannot drive: leave the threads as they are
            _blas = False
    return _blas or None


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the block with numpy's BLAS on one thread; the previous thread counts are restored after it.

    Blocks may nest and may run in several threads at once: the first to enter sets the limit and the
    last to leave restores the counts it found (the BLAS thread count is one setting for the process).
    """
    global _depth, _limiter
    ctrl = _blas_controller()
    if ctrl is None:
        yield
        return
    with _lock:
        if _depth == 0:
            _limiter = ctrl.limit(limits=1)  # takes effect now
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _limiter.restore_original_limits()
                _limiter = None
