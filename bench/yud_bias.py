"""Diagnosis: where the YUD horizon error comes from (signed offsets, by the camera's pitch; K sensitivity).

The horizon AUC of ``bench/attitude.py`` counts the error's size only. This script prints its sign: the
estimated horizon's vertical offset from the ground truth (the line through the two horizontal
ground-truth vanishing points) at the image's centre column, px (positive: the estimate is lower in the
image), for geomono's two configurations and the peer ``lu-vp-detect``, over all 51 training images and
split by where the true horizon lies (below the row ``--split-row``: the camera looks up). With
``--k-scan`` it repeats geomono's default with the intrinsics changed (focal scaled, principal point moved),
as a diagnosis of how much of the offset follows ``K``. The benchmark itself always uses the dataset's
``K``; choosing another from these numbers would be tuning to the test. With ``--self-calibrate`` it asks
the images instead of the scores: the principal point (and focal length) that makes the default
estimator's three vanishing points of each image, each refitted alone on its segments (no orthogonality),
most nearly orthogonal over the images (Caprile & Torre, IJCV 1990: orthogonal vanishing points fix the
principal point and the focal length), with a bootstrap over the images; the same fit on the ground
truth's own directions; and the AUC with each. No ground truth enters the first fit.

Run: ``python bench/yud_bias.py [--no-peer] [--k-scan] [--self-calibrate]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from attitude import Ours, Peer  # noqa: E402  (the benchmark's own wrappers)

from geomono import yud  # noqa: E402
from geomono.attitude import AttitudeConfig, manhattan_options, select_segments  # noqa: E402
from geomono.camera import Intrinsics  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.metrics.attitude import horizon_auc, horizon_error  # noqa: E402
from geomono.rotation import horizon_v_at  # noqa: E402
from geomono.segments import gray8  # noqa: E402
from geomono.vanishing import estimate_manhattan, lift_segments, refine_direction  # noqa: E402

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


def free_vanishing_points(image: np.ndarray, intr: Intrinsics, cfg: AttitudeConfig) -> np.ndarray | None:
    """(3, 3) homogeneous pixel vanishing points (columns) of the estimator's three segment families.

    The estimator's own labelling (``estimate_manhattan``), then each family's direction refitted alone
    (``refine_direction``: no orthogonality), mapped to pixels by ``K``. None unless all three are supported.
    """
    segs, _ = select_segments(gray8(image), cfg)
    rays = lift_segments(segs, intr.K)
    vr = estimate_manhattan(rays, np.random.default_rng(cfg.seed), **manhattan_options(cfg))
    if not vr.success or not all(vr.supported):
        return None
    w = (rays.lengths_px / rays.lengths_px.max()) ** cfg.weight_power
    dirs = [refine_direction(vr.R_cam_manhattan[:, j], rays, vr.labels == j, w)[0] for j in range(3)]
    return intr.K @ np.stack(dirs, axis=1)


def orthogonality_fit(vp_sets: list[np.ndarray], K0: np.ndarray, fit_focal: bool) -> np.ndarray:
    """``(cx, cy[, f])`` that make each set's three pixel vanishing points most nearly orthogonal through ``K``.

    Robust least squares (soft L1, scale 0.02) on the three pairwise cosines of every set; starts at ``K0``.
    """
    from scipy.optimize import least_squares

    def cosines(q):
        f = q[2] if fit_focal else K0[0, 0]
        Ki = np.linalg.inv(np.array([[f, 0.0, q[0]], [0.0, f, q[1]], [0.0, 0.0, 1.0]]))
        out = []
        for vps in vp_sets:
            d = Ki @ vps
            d = d / np.linalg.norm(d, axis=0)
            out += [d[:, 0] @ d[:, 1], d[:, 0] @ d[:, 2], d[:, 1] @ d[:, 2]]
        return np.array(out)

    q0 = [K0[0, 2], K0[1, 2]] + ([K0[0, 0]] if fit_focal else [])
    return least_squares(cosines, q0, loss="soft_l1", f_scale=0.02).x


def self_calibrate(frames, images, methods, low, seed: int = 0, draws: int = 200) -> None:
    """Print the principal point the images' own vanishing points imply, and the AUCs with it.

    ``methods[0]`` (the default estimator) labels the segments; the AUC rows are of ``methods[:2]``.
    """
    K0 = frames[0].intr.K
    cfg = methods[0].config
    sets = [v for fr in frames if (v := free_vanishing_points(images[fr.name], fr.intr, cfg)) is not None]
    gt_sets = [K0 @ fr.vps_cam for fr in frames]
    rng = np.random.default_rng(seed)
    boot = np.array(
        [orthogonality_fit([sets[i] for i in rng.integers(0, len(sets), len(sets))], K0, False) for _ in range(draws)]
    )
    fits = {
        "images, pp": orthogonality_fit(sets, K0, False),
        "images, pp and f": orthogonality_fit(sets, K0, True),
        "ground truth, pp": orthogonality_fit(gt_sets, K0, False),
    }
    print("\nself-calibration: principal point (and focal) that makes three vanishing points orthogonal")
    print(f"dataset K: cx {K0[0, 2]:.1f}, cy {K0[1, 2]:.1f}, f {K0[0, 0]:.1f} px")
    print(f"{len(sets)} of {len(frames)} images with three supported families (default estimator, no ground truth)")
    for name, q in fits.items():
        f = f", f {q[2]:.1f}" if len(q) > 2 else ""
        print(f"  {name:<18} cx {q[0]:.1f}, cy {q[1]:.1f}{f}")
    lo, hi = np.percentile(boot, [5, 95], axis=0)
    print(
        f"  bootstrap over the images ({draws} draws, seed {seed}), 5-95 %: cx {lo[0]:.1f}-{hi[0]:.1f}, "
        f"cy {lo[1]:.1f}-{hi[1]:.1f}"
    )
    print(header("method, intrinsics"))
    for m in methods[:2]:
        for name, q in fits.items():
            change = ((q[2] / K0[0, 0]) if len(q) > 2 else 1.0, q[0] - K0[0, 2], q[1] - K0[1, 2])
            print(row(f"{m.name.split()[-1]}, {name}", *offsets(m, frames, images, change), low))


def header(first: str) -> str:
    """The column heads of :func:`row`'s lines."""
    return f"{first:<34}{'AUC %':>7}  {'all':^13}   {'looking up':^13}   {'others':^13}"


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
    ap.add_argument(
        "--self-calibrate", action="store_true", help="the principal point the images' own vanishing points imply"
    )
    args = ap.parse_args(argv)
    frames = list(yud.iter_frames(Path(args.data) / "yud", "train"))
    images = {fr.name: read_image(fr.image_path) for fr in frames}
    low = np.array([horizon_v_at(fr.horizon, 319.5) > args.split_row for fr in frames])
    methods = [Ours(AttitudeConfig(), "geomono default"), Ours(AttitudeConfig.fast(), "geomono fast")]
    if not args.no_peer:
        methods.append(Peer(seed=0))
    print(f"YUD training split, {len(frames)} images; true horizon below row {args.split_row:g}: {low.sum()} images")
    print("signed offset of the estimated horizon at the centre column, px (+: estimate lower), mean / median")
    head = header("method")
    print(head)
    print("-" * len(head))
    for m in methods:
        print(row(m.name, *offsets(m, frames, images), low))
    if args.k_scan:
        print("\ngeomono default with changed intrinsics (diagnosis only; f scale, cx + dcx, cy + dcy px)")
        for change in K_SCAN:
            name = f"f x{change[0]:.2f}, dcx {change[1]:+.0f}, dcy {change[2]:+.0f}"
            print(row(name, *offsets(methods[0], frames, images, change), low))
    if args.self_calibrate:
        self_calibrate(frames, images, methods, low)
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
