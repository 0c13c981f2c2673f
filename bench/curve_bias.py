"""Diagnosis: the classical estimator's pitch on synthetic drives with and without curves and grade.

Renders ``--frames`` frames of ``geomono.synth.sequence.Drive`` for each seed, once with the road straight
and flat, once curved (the drive's own curves) and flat, once curved and graded (what ``geomono synth
--sequence`` writes), and prints the estimator's signed pitch error against the frames' truth (median,
mean, median absolute), for its default path, its vertical direction alone (the tilt of the vertical
vanishing direction re-fitted on its inliers, no orthogonality) and the fast path. The frames are
rendered in memory; nothing is written.

Run: ``python bench/curve_bias.py [--seeds 21,5,8] [--frames 12]``.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from geomono.attitude import AttitudeConfig, _tilt_from_direction, estimate_attitude
from geomono.camera import Intrinsics
from geomono.segments import detect_segments, fill_side_mask, gray8, segment_lengths
from geomono.synth.generate import SynthConfig
from geomono.synth.sequence import Drive
from geomono.vanishing import estimate_manhattan, lift_segments, refine_direction

ROADS = {"straight, flat": (False, False), "curved, flat": (True, False), "curved, graded": (True, True)}


def vertical_only_pitch(image: np.ndarray, intr: Intrinsics, cfg: AttitudeConfig) -> float:
    """Pitch (rad) of the vertical vanishing direction alone, re-fitted on the default fit's vertical inliers."""
    gray = gray8(image)
    segs = detect_segments(gray, cfg.detector, cfg.downscale)
    keep = segment_lengths(segs) >= cfg.min_length_frac * math.hypot(*gray.shape)
    keep[keep] = ~fill_side_mask(gray, segs[keep])
    rays = lift_segments(segs[keep], intr.K)
    vr = estimate_manhattan(rays, np.random.default_rng(cfg.seed), fit_lateral=cfg.fit_lateral)
    if not vr.success or not vr.supported[1]:
        return math.nan
    weights = (rays.lengths_px / rays.lengths_px.max()) ** cfg.weight_power
    d_vert, _ = refine_direction(vr.R_cam_manhattan[:, 1], rays, vr.labels == 1, weights)
    return _tilt_from_direction(d_vert, None)[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="21,5,8")
    ap.add_argument("--frames", type=int, default=12)
    args = ap.parse_args(argv)
    cfg_default, cfg_fast = AttitudeConfig(), AttitudeConfig.fast()
    print(f"signed pitch error, deg (estimate - truth): median / mean / median |.|, {args.frames} frames a drive")
    head = f"{'seed':>4}  {'road':<16}{'default':^24}{'vertical alone':^24}{'fast':^24}"
    print(head)
    print("-" * len(head))
    for seed in (int(s) for s in args.seeds.split(",")):
        for road, (curvy, hilly) in ROADS.items():
            drive = Drive(SynthConfig(), seed, curvy=curvy, hilly=hilly)
            errs = {"default": [], "vertical": [], "fast": []}
            for frame in drive.frames(args.frames):
                h, w = frame.image.shape[:2]
                intr = Intrinsics.from_K(SynthConfig().camera.K, w, h)
                truth = frame.pitch_rad
                errs["default"].append(estimate_attitude(frame.image, intr, cfg_default).pitch_rad - truth)
                errs["vertical"].append(vertical_only_pitch(frame.image, intr, cfg_default) - truth)
                errs["fast"].append(estimate_attitude(frame.image, intr, cfg_fast).pitch_rad - truth)

            def cell(e):
                e = np.degrees(np.array(e, dtype=np.float64))
                return f"{np.nanmedian(e):+6.3f} {np.nanmean(e):+6.3f} {np.nanmedian(np.abs(e)):5.3f}"

            print(
                f"{seed:>4}  {road:<16}{cell(errs['default']):^24}{cell(errs['vertical']):^24}{cell(errs['fast']):^24}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
