"""Diagnosis: where the YUD horizon error comes from (signed offsets, by the camera's pitch; K sensitivity).

The horizon AUC of ``bench/attitude.py`` counts the error's size only. This script prints its sign: the
estimated horizon's vertical offset from the ground truth (the line through the two horizontal
ground-truth vanishing points) at the image's centre column, px (positive: the estimate is lower in the
image), for geomono's two configurations and the peer ``lu-vp-detect``, over all 51 training images and
split by where the true horizon lies (below the row ``--split-row``: the camera looks up). With
``--k-scan`` it repeats geomono's default with the intrinsics changed (focal scaled, principal point moved),
as a diagnosis of how much of the offset follows ``K``. The benchmark itself always uses the dataset's
``K``; choosing another from these numbers would be tuning to the test.

Run: ``python bench/yud_bias.py [--no-peer] [--k-scan]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from attitude import Ours, Peer  # noqa: E402  (the benchmark's own wrappers)

from geomono import yud  # noqa: E402
from geomono.attitude import AttitudeConfig  # noqa: E402
from geomono.camera import Intrinsics  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.metrics.attitude import horizon_auc, horizon_error  # noqa: E402
from geomono.rotation import horizon_v_at  # noqa: E402

K_SCAN = [(1.0, 0.0, 0.0), (0.95, 0.0, 0.0), (1.05, 0.0, 0.0), (1.0, 0.0, -10.0), (1.0, 0.0, 10.0), (1.0, 26.0, 0.0)]


def offsets(method, frames, images, k_change=(1.0, 0.0, 0.0)):
    """Signed centre offsets (px) and horizon errors of one method over the frames."""
    scale, dcx, dcy = k_change
    off, err = [], []
    for fr in frames:
        K = fr.intr.K
        intr = Intrinsics(K[0, 0] * scale, K[1, 1] * scale, K[0, 2] + dcx, K[1, 2] + dcy, 640, 480)
        _, _, line, _ = method(images[fr.name], intr)
        err.append(horizon_error(line, fr.horizon, 640, 480))
        off.append(np.nan if line is None else float(horizon_v_at(line, 319.5) - horizon_v_at(fr.horizon, 319.5)))
    return np.array(off), np.array(err)


def row(name: str, off: np.ndarray, err: np.ndarray, low: np.ndarray) -> str:
    def cell(x):
        return f"{np.nanmean(x):6.2f} {np.nanmedian(x):6.2f}"

    return f"{name:<34}{100 * horizon_auc(err):7.2f}  {cell(off)}   {cell(off[low])}   {cell(off[~low])}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--split-row", type=float, default=300.0, help="true horizon below this row: 'looking up'")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--k-scan", action="store_true", help="geomono default with changed intrinsics (diagnosis)")
    args = ap.parse_args(argv)
    frames = list(yud.iter_frames(Path(args.data) / "yud", "train"))
    images = {fr.name: read_image(fr.image_path) for fr in frames}
    low = np.array([horizon_v_at(fr.horizon, 319.5) > args.split_row for fr in frames])
    methods = [Ours(AttitudeConfig(), "geomono default"), Ours(AttitudeConfig.fast(), "geomono fast")]
    if not args.no_peer:
        methods.append(Peer(seed=0))
    print(f"YUD training split, {len(frames)} images; true horizon below row {args.split_row:g}: {low.sum()} images")
    print("signed offset of the estimated horizon at the centre column, px (+: estimate lower), mean / median")
    head = f"{'method':<34}{'AUC %':>7}  {'all':^13}   {'looking up':^13}   {'others':^13}"
    print(head)
    print("-" * len(head))
    for m in methods:
        print(row(m.name, *offsets(m, frames, images), low))
    if args.k_scan:
        print("\ngeomono default with changed intrinsics (diagnosis only; f scale, cx + dcx, cy + dcy px)")
        for change in K_SCAN:
            name = f"f x{change[0]:.2f}, dcx {change[1]:+.0f}, dcy {change[2]:+.0f}"
            print(row(name, *offsets(methods[0], frames, images, change), low))
    # The ground truth's own two horizons, for scale: the vertical direction's vanishing line against the
    # line through the horizontal vanishing points.
    gap = np.array([horizon_v_at(fr.horizon_vertical, 319.5) - horizon_v_at(fr.horizon, 319.5) for fr in frames])
    print(
        "\nground truth: vertical-based horizon minus horizontal-VP horizon at the centre, px, mean / median: "
        f"all {gap.mean():.2f} / {np.median(gap):.2f}, looking up {gap[low].mean():.2f} / {np.median(gap[low]):.2f}, "
        f"others {gap[~low].mean():.2f} / {np.median(gap[~low]):.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
