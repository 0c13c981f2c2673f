"""Benchmark: the classical estimator with numpy's BLAS on one thread (shipped) against the same code without.

``geomono.attitude.estimate_attitude`` runs its body inside ``geomono.threads.single_threaded_blas``; the
body alone (``_estimate_attitude``) is the same code with numpy's BLAS left at its default threads. Both
run in this one process, in alternating blocks (each arm over all frames, the order swapped every pass),
so that a shared machine's drift hits both alike. Not frame by frame: the threads one arm leaves spinning
would slow the other arm's next frame.

(1) the estimator alone on the KITTI frames of ``../shared/data`` (default and fast configurations);
(2) the shipped detector (flip test, 2 torch threads) right after the fast estimator, on the frames of a
    KITTI-layout root (``--root``, e.g. a ``geomono perturb`` output), against the detector with no
    estimator before it: the time the detector loses to the BLAS threads left spinning.

The estimates are checked to be identical with and without the limit. Run: ``python bench/blas_threads.py
--root /tmp/valt_pert [--frames 30] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from attitude import kitti_frames  # noqa: E402

from geomono.attitude import AttitudeConfig, _estimate_attitude, estimate_attitude  # noqa: E402
from geomono.malloc import keep_freed_memory


def unlimited(image, intr, config):
    """The estimator's body without the BLAS limit."""
    return _estimate_attitude(image, intr, config, time.perf_counter())


ARMS = {"one BLAS thread (shipped)": estimate_attitude, "default BLAS threads": unlimited}


def bench_estimator(data: Path, repeats: int) -> None:
    frames = list(kitti_frames(data / "kitti_object" / "training"))
    configs = {"default": AttitudeConfig(), "fast": AttitudeConfig.fast()}
    times = {(c, a): [] for c in configs for a in ARMS}
    same = True
    angles = {}
    for rep in range(repeats + 1):  # the first pass is the warm-up
        for a in list(ARMS) if rep % 2 == 0 else list(ARMS)[::-1]:
            for c, cfg in configs.items():
                for i, (_, img, intr) in enumerate(frames):
                    t0 = time.perf_counter()
                    r = ARMS[a](img, intr, cfg)
                    if rep:
                        times[(c, a)].append((time.perf_counter() - t0) * 1e3)
                    got = (r.pitch_rad, r.roll_rad, r.yaw_rad)
                    same &= angles.setdefault((c, i), got) == got
    print(f"(1) estimator alone, {len(frames)} KITTI frames x {repeats}, ms per frame (median / min)")
    for (c, a), v in times.items():
        print(f"  {c:<8} {a:<28} {np.median(v):7.1f} {np.min(v):7.1f}")
    print(f"  estimates identical with and without the limit: {same}")


def bench_detector(root: Path, n_frames: int, repeats: int, arms=None, config=None, title=None) -> None:
    """The shipped detector right after each estimator arm, in alternating blocks.

    ``arms``: name -> ``f(image, intr, config)``, or None for no estimator (default: no estimator and the
    two BLAS arms); ``config``: the estimator's configuration (default: the fast path).
    """
    import torch

    from detector.infer import Detector, KittiBoxDetector
    from geomono.images import read_image
    from geomono.inputs import expand_inputs
    from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib
    from geomono.pipeline import detect_frame

    torch.set_num_threads(2)
    det = Detector.from_weights(None, flip_test=True)
    frames = []
    for fr in list(expand_inputs([root]))[:n_frames]:
        img = read_image(fr.image_path)
        t_cam = calib_camera_offset_m(fr.calib_path)
        intr = intrinsics_from_calib(fr.calib_path, img.shape[1], img.shape[0])
        frames.append((img, intr, KittiBoxDetector(det, t_cam), t_cam))
    cfg = AttitudeConfig.fast() if config is None else config
    arms = {"no estimator": None, **ARMS} if arms is None else arms
    att_ms = {a: [] for a in arms}
    det_ms = {a: [] for a in arms}
    for rep in range(repeats + 1):
        for a in list(arms) if rep % 2 == 0 else list(arms)[::-1]:
            for img, intr, kd, t_cam in frames:
                t0 = time.perf_counter()
                att = arms[a](img, intr, cfg) if arms[a] else None
                t1 = time.perf_counter()
                res = detect_frame(img, intr, kd, att, t_cam_m=t_cam)
                if rep:
                    att_ms[a].append((t1 - t0) * 1e3)
                    det_ms[a].append(res.time_ms["detect_ms"])
    title = title or "(2) fast estimator then the detector"
    print(f"\n{title}, {len(frames)} frames of {root} x {repeats}, median ms per frame")
    print(f"  {'':<28} {'attitude':>9} {'detector':>9} {'attitude / detector':>20}")
    for a in arms:
        at, dt = np.median(att_ms[a]), np.median(det_ms[a])
        print(f"  {a:<28} {at:9.1f} {dt:9.1f} {at / dt:19.0%}")


def main(argv=None) -> int:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    ap.add_argument("--root", type=Path, help="KITTI-layout root for (2); without it only (1) runs")
    ap.add_argument("--frames", type=int, default=30, help="frames of --root for (2)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    print(f"machine: {os.cpu_count()} cores; load average at start {os.getloadavg()[0]:.2f}")
    bench_estimator(args.data, args.repeats)
    if args.root:
        bench_detector(args.root, args.frames, args.repeats)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
