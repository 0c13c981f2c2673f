"""Benchmark: line segments detected in horizontal bands (``detect_segments(bands=2)``) against one call.

For LSD at native resolution (the default path's detector) and FLD at half resolution (the fast path's), on
the KITTI frames and the YUD training images of ``../shared/data``:

- how much of the segments (20 px and longer) of one call lie along the banded ones and back
  (``geomono.segments.covered_fraction``, 1 px, 3 degrees), median and minimum over the images;
- of the one-call segments that cross the seam, how many have a banded segment along them over at least
  90 % of their length (the pieces were joined);
- the detection time per KITTI frame, median of the per-frame minima over ``--repeats`` calls, the two
  alternating frame by frame in one process;
- with ``--root`` (a KITTI-layout root, e.g. a ``geomono perturb`` output): the default estimator with one
  call and with two bands, each followed by the shipped detector with the flip test, as
  ``geomono detect --attitude classical`` runs them (``bench/blas_threads.py``'s loop, alternating blocks).

The estimator's accuracy with bands is measured by ``bench/attitude.py --bands 2`` (BENCHMARKS.md).

Run: ``python bench/bands.py [--repeats 5] [--root DIR --frames 30]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from attitude import kitti_frames  # noqa: E402  (the attitude benchmark's frame reader)

from geomono import yud  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.segments import covered_fraction, detect_segments, gray8, segment_lengths  # noqa: E402

DATA = Path(os.environ.get("GEOMONO_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
DETECTORS = (("lsd", 1.0), ("fld", 0.5))


def seam_joins(whole: np.ndarray, banded: np.ndarray, seam: float) -> tuple[int, int]:
    """(one-call segments crossing ``seam`` by more than 3 px each way, those with a banded one along 90 %)."""
    lengths = segment_lengths(whole)
    crossing = (np.minimum(whole[:, 1], whole[:, 3]) < seam - 3) & (np.maximum(whole[:, 1], whole[:, 3]) > seam + 3)
    d = banded[:, 2:] - banded[:, :2]
    lb = np.hypot(d[:, 0], d[:, 1])
    joined = 0
    for s, length in zip(whole[crossing], lengths[crossing]):
        u = (s[2:] - s[:2]) / length
        n = np.array([-u[1], u[0]])
        along = np.abs(d @ u) >= np.cos(np.radians(3.0)) * lb
        close = (np.abs((banded[:, :2] - s[:2]) @ n) < 1.5) & (np.abs((banded[:, 2:] - s[:2]) @ n) < 1.5)
        joined += bool(lb[along & close].max(initial=0.0) >= 0.9 * length)
    return int(crossing.sum()), joined


def main(argv=None) -> int:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--root", type=Path, help="KITTI-layout root: also time the detector after the estimator")
    ap.add_argument("--frames", type=int, default=30, help="frames of --root")
    args = ap.parse_args(argv)
    kitti = [gray8(img) for _, img, _ in kitti_frames(DATA / "kitti_object" / "training")]
    yud_imgs = [gray8(read_image(fr.image_path)) for fr in yud.iter_frames(DATA / "yud")]
    if not kitti or not yud_imgs:
        raise SystemExit(f"bands: no KITTI frames or YUD images under {DATA}")
    print(f"load average {os.getloadavg()[0]:.2f}; {len(kitti)} KITTI frames, {len(yud_imgs)} YUD images")
    hdr = (
        f"{'detector':<10} {'images':<6} {'one call in bands':>18} {'bands in one call':>18}"
        f" {'seam-crossing':>14} {'joined':>7}"
    )
    print("coverage (median / min over the images), seam-crossing segments of one call and how many were joined")
    print(hdr)
    for method, scale in DETECTORS:
        for name, imgs in (("KITTI", kitti), ("YUD", yud_imgs)):
            fwd, back, crossing, joined = [], [], 0, 0
            for g in imgs:
                whole = detect_segments(g, method, scale)
                banded = detect_segments(g, method, scale, bands=2)
                whole, banded = whole[segment_lengths(whole) >= 20], banded[segment_lengths(banded) >= 20]
                fwd.append(covered_fraction(whole, banded))
                back.append(covered_fraction(banded, whole))
                seam = round(g.shape[0] * scale / 2) / scale  # the seam row of two bands, input px
                c, j = seam_joins(whole, banded, seam)
                crossing, joined = crossing + c, joined + j
            label = f"{method} x{scale:g}"
            print(
                f"{label:<10} {name:<6} {np.median(fwd):>11.4f} {min(fwd):.4f} {np.median(back):>11.4f} {min(back):.4f}"
                f" {crossing:>14} {joined:>7}"
            )
    print(f"\ndetection time per KITTI frame, ms (median over frames of the minimum of {args.repeats} calls)")
    print(f"{'detector':<10} {'one call':>9} {'2 bands':>9}")
    for method, scale in DETECTORS:
        times = {1: [], 2: []}
        for g in kitti:
            for bands in (1, 2):
                detect_segments(g, method, scale, bands=bands)  # warm-up
            best = {1: np.inf, 2: np.inf}
            for _ in range(args.repeats):
                for bands in (1, 2):
                    t0 = time.perf_counter()
                    detect_segments(g, method, scale, bands=bands)
                    best[bands] = min(best[bands], time.perf_counter() - t0)
            for bands in (1, 2):
                times[bands].append(1000.0 * best[bands])
        label = f"{method} x{scale:g}"
        print(f"{label:<10} {np.median(times[1]):>9.1f} {np.median(times[2]):>9.1f}")
    if args.root:
        from dataclasses import replace

        from blas_threads import bench_detector

        from geomono.attitude import AttitudeConfig, estimate_attitude

        arms = {
            "default, one call": estimate_attitude,
            "default, 2 bands": lambda img, intr, cfg: estimate_attitude(img, intr, replace(cfg, bands=2)),
        }
        bench_detector(args.root, args.frames, 3, arms, AttitudeConfig(), "the default estimator then the detector")
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
