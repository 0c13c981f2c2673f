"""Benchmark: the held-out KITTI recovered rotation over many warp draws, classical vs learned vs fused.

``bench/compare.py`` scores the held-out frames (000012-000014, never trained on) on one draw of 20 warps
a frame. With three frames, a median over 60 warps moves with the draw: this script repeats that exact
protocol for the draw seeds ``0 .. --draws - 1`` (seed 0 is compare's ``--seed 0`` folder) and reports
each draw's medians and their spread. Only the warps change between draws; the classical estimator's
RANSAC seed stays 0, the learned weights and the fusion's calibrations are the shipped ones.

Recovered rotation: ``estimate(warped)`` against ``applied o estimate(unwarped)``
(:func:`geomono.metrics.attitude.recovered_perturbation_error`), which removes each frame's own attitude.
With ``--fixed-weights W,...`` it also scores fixed mixtures ``W * learned + (1 - W) * classical``
(the same weight on every image, no gate): whether any one weight would beat both inputs, where the
fusion's per-image inverse-variance weights do not. With ``--aligned`` it also scores the fusion of the learned
estimate shifted, per frame, by the classical-minus-learned difference on the unwarped frame (a diagnosis: the
two methods' disagreement about each frame's own tilt taken out, which moves the fused value between them as
the weights change from a frame to its warps; :func:`aligned`).
Last, :func:`detector.attitude_net.border_probe` on each frame: whether the net reads a warp from the scene
or from the black border the warp leaves (warped frames alone cannot tell the two apart).

The three KITTI frames are the learned regressor's validation frames: no training step saw them, but its
variants were chosen on them (``detector/weights/ATTITUDE.md``). ``--frames dashcam`` scores instead the 8
Udacity advanced-lane-lines stills (1280x720, another camera, car and roads), on which nothing of the shipped
regressor was trained or chosen: undistorted with the chessboard fit of their ``camera_cal`` images
(``geomono intrinsics``' fit), that fit's ``K`` their intrinsics. Each frame's own medians are printed too.

    python bench/heldout_draws.py --draws 10 [--frames kitti|dashcam] [--fixed-weights 0.5,0.7,0.9] [--aligned]
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from detector.attitude_train import VAL_KITTI_FRAMES as HELD_OUT  # noqa: E402  (the frames training holds out)
from geomono.attitude import AttitudeConfig, estimate_attitude  # noqa: E402
from geomono.compare import fuse_frame  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.kitti import intrinsics_from_calib  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.metrics.attitude import recovered_perturbation_error  # noqa: E402
from geomono.rectify import perturb_image  # noqa: E402
from geomono.rotation import R_cam_level_from_angles  # noqa: E402
from geomono.uncertainty import calibrations_for  # noqa: E402

METHODS = ("classical", "learned", "fused")


def estimates(image, intr, classical, learned) -> dict:
    """The three methods' attitudes of one image, fused as ``bench/compare.py`` fuses them."""
    est = {"classical": classical(image, intr), "learned": learned(image, intr)}
    est["fused"] = fuse_frame(
        [est["learned"], est["classical"]], calibrations=calibrations_for(("learned", "classical"))
    )
    return est


def mixed(est: dict, weight: float) -> tuple[float, float] | None:
    """``weight * learned + (1 - weight) * classical``, (pitch, roll) rad; None unless both are valid."""
    c, lr = est["classical"], est["learned"]
    if not (c.valid and lr.valid):
        return None
    return tuple(weight * a + (1.0 - weight) * b for a, b in ((lr.pitch_rad, c.pitch_rad), (lr.roll_rad, c.roll_rad)))


def offset(est: dict) -> tuple[float, float] | None:
    """Classical minus learned (pitch, roll), rad, on one image; None unless both are valid."""
    c, lr = est["classical"], est["learned"]
    if not (c.valid and lr.valid):
        return None
    return c.pitch_rad - lr.pitch_rad, c.roll_rad - lr.roll_rad


def aligned(est: dict, shift: tuple[float, float] | None) -> tuple[float, float] | None:
    """The fusion of the learned estimate moved by ``shift`` (rad) and the classical one: (pitch, roll) rad or None."""
    c, lr = est["classical"], est["learned"]
    if shift is None or not (c.valid and lr.valid):
        return None
    moved = replace(lr, pitch_rad=lr.pitch_rad + shift[0], roll_rad=lr.roll_rad + shift[1])
    f = fuse_frame([moved, c], calibrations=calibrations_for(("learned", "classical")))
    return (f.pitch_rad, f.roll_rad) if f.valid else None


def run_draw(
    frames,
    seed: int,
    per_frame: int,
    sigma_deg: float,
    bases: dict,
    classical,
    learned,
    changes: dict,
    fixed_weights=(),
    shifts: dict | None = None,
) -> dict:
    """Recovered-rotation |errors|, deg, ``(n, 2)`` pitch and roll per method, for the draw ``seed``.

    The rotations are drawn exactly as ``bench/compare.py``'s ``perturbed_kitti_root`` draws them.
    ``changes[(frame, method)]`` collects ``(applied roll, estimated roll change)`` pairs, deg. Each of
    ``fixed_weights`` adds the key ``w`` (a float): the errors of :func:`mixed` with that weight; ``shifts``
    (frame -> :func:`offset` of its unwarped image) the key ``"aligned"``: those of :func:`aligned`.
    """
    rng = np.random.default_rng(seed)
    errs = {m: [] for m in (*METHODS, *fixed_weights, *(("aligned",) if shifts is not None else ()))}
    for name, image, intr in frames:
        for _ in range(per_frame):
            p, r = np.radians(rng.normal(0.0, sigma_deg, 2))
            warped = perturb_image(image, intr.K, R_cam_level_from_angles(p, r)).image
            est = estimates(warped, intr, classical, learned)
            for m in METHODS:
                a, o = est[m], bases[name][m]
                if not (a.valid and o.valid):
                    errs[m].append((math.inf, math.inf))
                    continue
                e = recovered_perturbation_error((o.pitch_rad, o.roll_rad), (a.pitch_rad, a.roll_rad), (p, r))
                errs[m].append(tuple(abs(math.degrees(x)) for x in e))
                changes.setdefault((name, m), []).append((math.degrees(r), math.degrees(a.roll_rad - o.roll_rad)))
            for w in fixed_weights:
                a, o = mixed(est, w), mixed(bases[name], w)
                e = (math.inf, math.inf) if a is None or o is None else recovered_perturbation_error(o, a, (p, r))
                errs[w].append(tuple(abs(math.degrees(x)) for x in e))
            if shifts is not None:
                a, o = aligned(est, shifts[name]), aligned(bases[name], shifts[name])
                e = (math.inf, math.inf) if a is None or o is None else recovered_perturbation_error(o, a, (p, r))
                errs["aligned"].append(tuple(abs(math.degrees(x)) for x in e))
    return {m: np.array(v) for m, v in errs.items()}


def dashcam_frames(data: Path) -> list:
    """The 8 Udacity advanced-lane-lines stills, undistorted by their chessboard fit: ``(name, image, Intrinsics)``."""
    from geomono.camera import Intrinsics
    from geomono.cli.intrinsics import calibrate_chessboard
    from geomono.images import Undistortion

    root = data / "dashcam" / "udacity_advanced_lane_lines"
    fit = calibrate_chessboard(sorted((root / "camera_cal").glob("calibration*.jpg")), (9, 6))
    w, h = fit.image_size
    undistort = Undistortion(fit.K, fit.dist, w, h)
    print(
        f"dashcam stills: chessboard fit of {len(fit.found)} boards, rms {fit.rms_px:.2f} px, fx {fit.K[0, 0]:.1f}, "
        f"cx {fit.K[0, 2]:.1f}, cy {fit.K[1, 2]:.1f}; k1 {fit.dist[0]:+.3f}"
    )
    frames = []
    for path in sorted((root / "test_images").glob("*.jpg")):
        image = read_image(path)[:h, :w]
        frames.append((path.stem, undistort(image), Intrinsics.from_K(fit.K, w, h)))
    return frames


def main(argv=None) -> int:
    """Run the draws, print a row per draw and a summary table."""
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "data")
    ap.add_argument("--draws", type=int, default=10, help="draw seeds 0 .. N-1")
    ap.add_argument("--per-frame", type=int, default=20)
    ap.add_argument("--sigma-deg", type=float, default=1.0)
    ap.add_argument("--target-deg", type=float, default=0.3, help="the learned regressor's target, median")
    ap.add_argument("--weights", type=Path, default=None, help="learned weights (default: the shipped ones)")
    ap.add_argument(
        "--frames",
        choices=("kitti", "dashcam"),
        default="kitti",
        help="kitti: the regressor's three validation frames (default); dashcam: the 8 Udacity stills, never used",
    )
    ap.add_argument(
        "--fixed-weights",
        default="",
        help="comma-separated weights W in [0, 1]: also score W * learned + (1 - W) * classical on every image",
    )
    ap.add_argument(
        "--aligned",
        action="store_true",
        help="also score the fusion with the learned input shifted per frame to agree with the classical one on the "
        "unwarped frame (a diagnosis)",
    )
    args = ap.parse_args(argv)
    if args.draws < 1:
        ap.error("--draws must be at least 1")
    try:
        fixed = tuple(float(x) for x in args.fixed_weights.split(",") if x.strip())
    except ValueError:
        ap.error(f"--fixed-weights: not a comma-separated list of numbers: {args.fixed_weights!r}")
    if any(not 0.0 <= w <= 1.0 for w in fixed):
        ap.error(f"--fixed-weights: every weight must be in [0, 1], got {args.fixed_weights!r}")

    from detector.attitude_net import border_probe, load_default_estimator
    from geomono.errors import DetectorError

    try:
        estimator = load_default_estimator(args.weights)
    except DetectorError as exc:
        ap.error(str(exc))
    learned, net = estimator.estimate, estimator.model
    config = AttitudeConfig()

    def classical(im, intr):
        return estimate_attitude(im, intr, config)

    if args.frames == "dashcam":
        frames = dashcam_frames(args.data)
        what = f"{len(frames)} dashcam stills (never trained or chosen on)"
    else:
        kitti = args.data / "kitti_object" / "training"
        frames = []
        for name in HELD_OUT:
            image = read_image(kitti / "image_2" / f"{name}.png")
            frames.append(
                (name, image, intrinsics_from_calib(kitti / "calib" / f"{name}.txt", image.shape[1], image.shape[0]))
            )
        what = f"KITTI {'/'.join(HELD_OUT)} (the regressor's validation frames)"
    names = [name for name, _, _ in frames]
    bases = {name: estimates(image, intr, classical, learned) for name, image, intr in frames}

    shifts = {name: offset(est) for name, est in bases.items()} if args.aligned else None
    extra = (*fixed, *(("aligned",) if args.aligned else ()))
    medians = {m: [] for m in (*METHODS, *extra)}  # per draw: (pitch, roll) medians
    per_frame: dict = {}  # (method, frame) -> the |errors| of all draws
    head = "".join(f"{m + ' pitch':>16}{'roll':>7}" for m in METHODS)
    print(f"recovered rotation, {what}, {args.per_frame} warps a frame, median |error| deg")
    print(f"{'draw':>4}{head}   fused better than both")
    changes: dict = {}
    for seed in range(args.draws):
        errs = run_draw(frames, seed, args.per_frame, args.sigma_deg, bases, classical, learned, changes, fixed, shifts)
        for w in extra:
            medians[w].append(np.median(errs[w], axis=0))
        for m in METHODS:
            for j, name in enumerate(names):
                per_frame.setdefault((m, name), []).append(errs[m][j * args.per_frame : (j + 1) * args.per_frame])
        row = f"{seed:>4}"
        for m in METHODS:
            med = np.median(errs[m], axis=0)
            medians[m].append(med)
            row += f"{med[0]:>16.3f}{med[1]:>7.3f}"
        wins = [medians["fused"][-1][i] < min(medians["classical"][-1][i], medians["learned"][-1][i]) for i in (0, 1)]
        print(row + f"   pitch {'yes' if wins[0] else 'no'}, roll {'yes' if wins[1] else 'no'}", flush=True)

    print(f"\nover {args.draws} draws: median of the draws' medians (min-max)")
    print(f"{'method':<10}{'pitch':>22}{'roll':>22}   draws with both <= {args.target_deg:g} deg")
    for m in METHODS:
        a = np.array(medians[m])
        cells = "".join(f"{np.median(a[:, i]):>10.3f} ({a[:, i].min():.3f}-{a[:, i].max():.3f})" for i in (0, 1))
        print(f"{m:<10}{cells}   {int(np.sum(np.all(a <= args.target_deg, axis=1)))} of {len(a)}")
    print("\nper frame, all draws together: median |error| pitch / roll, deg")
    print(f"{'frame':<16}" + "".join(f"{m:>18}" for m in METHODS))
    for name in names:
        cells = ""
        for m in METHODS:
            e = np.concatenate(per_frame[(m, name)])
            cells += f"{np.median(e[:, 0]):>11.3f} /{np.median(e[:, 1]):>5.3f}"
        print(f"{name:<16}{cells}")
    c, lr, f = (np.array(medians[m]) for m in METHODS)
    for i, angle in enumerate(("pitch", "roll")):
        n = int(np.sum(f[:, i] < np.minimum(c[:, i], lr[:, i])))
        print(f"fused better than both inputs in {angle}: {n} of {len(f)} draws")
    if fixed:
        print("\nfixed mixtures W * learned + (1 - W) * classical, the same W on every image, no gate")
        print(f"{'W':<10}{'pitch':>22}{'roll':>22}   draws better than both inputs (pitch, roll)")
        for w in fixed:
            a = np.array(medians[w])
            cells = "".join(f"{np.median(a[:, i]):>10.3f} ({a[:, i].min():.3f}-{a[:, i].max():.3f})" for i in (0, 1))
            wins = [int(np.sum(a[:, i] < np.minimum(c[:, i], lr[:, i]))) for i in (0, 1)]
            print(f"{w:<10g}{cells}   {wins[0]}, {wins[1]} of {len(a)}")
    if args.aligned:
        print(
            "\nthe fusion with the learned input shifted per frame by classical - learned on the unwarped frame, deg:"
        )
        print(
            "  "
            + ", ".join(f"{name} {np.degrees(v[0]):+.3f} / {np.degrees(v[1]):+.3f}" for name, v in shifts.items() if v)
        )
        a = np.array(medians["aligned"])
        cells = "".join(f"{np.median(a[:, i]):>10.3f} ({a[:, i].min():.3f}-{a[:, i].max():.3f})" for i in (0, 1))
        wins = [int(np.sum(a[:, i] < np.minimum(c[:, i], lr[:, i]))) for i in (0, 1)]
        print(f"{'method':<10}{'pitch':>22}{'roll':>22}   draws better than both inputs (pitch, roll)")
        print(f"{'aligned':<10}{cells}   {wins[0]}, {wins[1]} of {len(a)}")
    # How closely each method follows an applied roll: least-squares slope of the estimated roll change on
    # the applied roll, all draws of a frame together (1 = follows it exactly, 0 = does not see it).
    print("\nslope of the estimated roll change on the applied roll, per frame (all draws)")
    print(f"{'method':<10}" + "".join(f"{name[-9:]:>10}" for name in names))
    for m in METHODS:
        slopes = [np.polyfit(*np.array(changes[(name, m)]).T, 1)[0] for name in names]
        print(f"{m:<10}" + "".join(f"{x:>10.2f}" for x in slopes))
    # Does the net read the warps from their black border rather than from the scene? (border_probe)
    print("\nborder probe, learned: read change between +-2 deg warps, each with its own border / both with the")
    print("border of the pair (a net that reads the border gives about 0 there); applied 4.00 deg")
    print(f"{'frame':<8}{'border':>8}{'pitch own':>11}{'shared':>8}{'roll own':>10}{'shared':>8}")
    for name, image, intr in frames:
        probe = border_probe(net, image, intr.K)
        (po, ps), (ro, rs) = probe["pitch"], probe["roll"]
        print(f"{name:<8}{probe['border_fraction']:>8.3f}{po:>11.2f}{ps:>8.2f}{ro:>10.2f}{rs:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
