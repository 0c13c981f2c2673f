"""Diagnosis: the classical estimator's pitch on synthetic drives with and without curves and grade.

Renders ``--frames`` frames of ``geomono.synth.sequence.Drive`` for each seed, once with the road straight
and flat, once curved (the drive's own curves) and flat, once curved and graded (what ``geomono synth
--sequence`` writes), and prints the estimator's signed pitch error against the frames' truth (median,
mean, median absolute), for its default path, its vertical direction alone (the tilt of the vertical
vanishing direction re-fitted on the default fit's inliers, no orthogonality: ``extra["tilt_vertical_rad"]``
with ``tilt_from_vertical``) and the fast path. The frames are
rendered in memory; nothing is written.

Run: ``python bench/curve_bias.py [--seeds 21,5,8] [--frames 12]``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from geomono.attitude import AttitudeConfig, estimate_attitude
from geomono.camera import Intrinsics
from geomono.synth.generate import SynthConfig
from geomono.synth.sequence import Drive

ROADS = {"straight, flat": (False, False), "curved, flat": (True, False), "curved, graded": (True, True)}


def vertical_only_pitch(image: np.ndarray, intr: Intrinsics, cfg: AttitudeConfig) -> float:
    """Pitch (rad) of the vertical vanishing direction alone, re-fitted on the fit's vertical inliers.

    The estimator computes it with ``tilt_from_vertical`` (the same segments and orthogonal fit as ``cfg``).
    """
    att = estimate_attitude(image, intr, replace(cfg, tilt_from_vertical=True))
    tilt = att.extra.get("tilt_vertical_rad")
    return math.nan if tilt is None else tilt[0]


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
