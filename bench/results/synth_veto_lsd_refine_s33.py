"""Session 33's synthetic veto of a default-path candidate: LSD with the segment refinement (``refine=True``).

200 independent ``geomono synth`` frames (seeds 0 and 1, 100 each, sigma 1 deg, effects on), |estimate - truth| of
the shipped default and the candidate. Run: ``python bench/results/synth_veto_lsd_refine_s33.py`` (about a minute).
"""

import math

import numpy as np

from geomono.attitude import AttitudeConfig, estimate_attitude
from geomono.synth.generate import SynthConfig, synth_frame

cfg = SynthConfig(sigma_rad=math.radians(1.0), effects=True)
intr = cfg.camera.intrinsics
frames = [synth_frame(cfg, seed, i) for seed in (0, 1) for i in range(100)]
for name, config in (("shipped", AttitudeConfig()), ("lsd+refine", AttitudeConfig(refine=True))):
    pitch, roll, invalid = [], [], 0
    for f in frames:
        a = estimate_attitude(f.image, intr, config)
        if not a.valid:
            invalid += 1
            continue
        pitch.append(abs(math.degrees(a.pitch_rad - f.pitch_rad)))
        roll.append(abs(math.degrees(a.roll_rad - f.roll_rad)))
    p, r = np.array(pitch), np.array(roll)
    print(
        f"{name:12s} invalid {invalid}  pitch med/p90/mean {np.median(p):.4f}/{np.quantile(p, 0.9):.3f}/{p.mean():.3f}"
        f"  roll med/p90/mean {np.median(r):.4f}/{np.quantile(r, 0.9):.3f}/{r.mean():.3f}"
    )
