"""Benchmark: the classical estimator on independent synthetic frames, |error| against the frames' true attitude.

A check of the renderer as much as of the estimator: a frame whose straight edges are drawn bent (session 25:
the road's edges near the camera, from clamped vertices) reads its pitch off. Frames of ``geomono synth``'s
default configuration (pitch and roll ~ N(0, sigma), effects on), rendered in memory.

Run: ``python bench/synth_attitude.py [--frames 30] [--seed 0] [--sigma-deg 1]``
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from geomono.attitude import estimate_attitude
from geomono.synth.generate import SynthConfig, synth_frame


def main(argv=None) -> int:
    """Print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sigma-deg", type=float, default=1.0)
    args = ap.parse_args(argv)
    cfg = SynthConfig(sigma_rad=math.radians(args.sigma_deg), effects=True)
    intr = cfg.camera.intrinsics
    pitch, roll = [], []
    for i in range(args.frames):
        frame = synth_frame(cfg, args.seed, i)
        att = estimate_attitude(frame.image, intr)
        if att.valid:
            pitch.append(abs(math.degrees(att.pitch_rad - frame.pitch_rad)))
            roll.append(abs(math.degrees(att.roll_rad - frame.roll_rad)))
    print(f"{args.frames} synthetic frames, seed {args.seed}, sigma {args.sigma_deg:g} deg: {len(pitch)} valid")
    print("angle   median |err| deg   mean |err| deg")
    for name, err in (("pitch", pitch), ("roll", roll)):
        print(f"{name:<8}{np.median(err):>16.3f}{np.mean(err):>17.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
