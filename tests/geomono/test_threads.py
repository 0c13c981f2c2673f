import subprocess
import sys

import numpy as np
import pytest
import threadpoolctl
from attitude_scenes import K_KITTI, SIZE_KITTI, draw_segments, manhattan_segments

import geomono.threads as threads
from geomono.attitude import AttitudeConfig, _estimate_attitude, estimate_attitude
from geomono.camera import Intrinsics


def _blas_threads(ctrl=None) -> list[int]:
    """Thread counts of the BLAS libraries that single_threaded_blas drives (numpy's), or of ``ctrl``'s."""
    ctrl = ctrl or threads._blas_controller()
    return [] if ctrl is None else [i["num_threads"] for i in ctrl.info()]


def test_single_threaded_blas_limits_inside_and_restores_after():
    before = _blas_threads()
    if not before:
        pytest.skip("numpy is linked to no BLAS that threadpoolctl can drive")
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        with threads.single_threaded_blas():
            assert _blas_threads() == [1] * len(before)
        assert _blas_threads() == [2] * len(before)
    assert _blas_threads() == before


def test_without_a_controllable_blas_it_is_a_no_op(monkeypatch):
    ctrl = threads._blas_controller()
    if ctrl is None:
        pytest.skip("numpy is linked to no BLAS that threadpoolctl can drive")
    monkeypatch.setattr(threads, "_blas", False)
    with threadpoolctl.threadpool_limits(2, user_api="blas"):  # else vacuous where BLAS runs one thread anyway
        before = _blas_threads(ctrl)
        assert before and set(before) == {2}
        with threads.single_threaded_blas():
            assert _blas_threads(ctrl) == before


@pytest.mark.parametrize("config", [AttitudeConfig(), AttitudeConfig.fast()], ids=["default", "fast"])
def test_estimator_gives_the_same_angles_with_and_without_the_limit(config):
    rng = np.random.default_rng(11)
    segs, _ = manhattan_segments(rng, 0.03, -0.02, 0.2, per_axis=(40, 40, 40), noise_px=0.3, n_outliers=30)
    img = draw_segments(segs, SIZE_KITTI)
    intr = Intrinsics.from_K(K_KITTI, *SIZE_KITTI)
    limited = estimate_attitude(img, intr, config)
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        free = _estimate_attitude(img, intr, config, 0.0)
    assert limited.valid and free.valid
    assert (limited.pitch_rad, limited.roll_rad, limited.yaw_rad) == (free.pitch_rad, free.roll_rad, free.yaw_rad)


def test_nested_and_overlapping_blocks_restore_the_counts_only_at_the_last_exit():
    before = _blas_threads()
    if not before:
        pytest.skip("numpy is linked to no BLAS that threadpoolctl can drive")
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        outer = threads.single_threaded_blas()
        inner = threads.single_threaded_blas()
        outer.__enter__()
        inner.__enter__()
        outer.__exit__(None, None, None)  # a block of another thread ends first
        assert _blas_threads() == [1] * len(before)
        inner.__exit__(None, None, None)
        assert _blas_threads() == [2] * len(before)


def test_finds_numpys_blas_even_when_imported_first():
    if not _blas_threads():
        pytest.skip("numpy is linked to no BLAS that threadpoolctl can drive")
    # threadpoolctl sees loaded libraries only; the module loads numpy itself before it looks.
    code = "import geomono.threads as t; c = t._blas_controller(); print(0 if c is None else len(c.lib_controllers))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert int(out) >= 1
