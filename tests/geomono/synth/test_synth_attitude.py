"""The classical attitude estimator reads the generated attitude back from generated images (issue 3)."""

import math

import numpy as np

from geomono.attitude import estimate_attitude
from geomono.camera import Intrinsics
from geomono.synth.generate import SynthConfig, synth_frame


def test_classical_estimator_recovers_generated_attitude():
    cfg = SynthConfig(sigma_rad=math.radians(1.5))
    intr = Intrinsics.from_P(cfg.camera.P2, cfg.camera.width, cfg.camera.height)
    pitch_err, roll_err, true_pitch = [], [], []
    for i in range(8):
        frame = synth_frame(cfg, 5, i)
        att = estimate_attitude(frame.image, intr)
        assert att.valid, att.reason
        pitch_err.append(math.degrees(att.pitch_rad - frame.pitch_rad))
        roll_err.append(math.degrees(att.roll_rad - frame.roll_rad))
        true_pitch.append(math.degrees(frame.pitch_rad))
    # The generated attitudes spread over degrees; the estimates follow them to a fraction of that.
    assert np.std(true_pitch) > 0.5
    assert np.median(np.abs(pitch_err)) < 0.25 and np.max(np.abs(pitch_err)) < 0.6
    assert np.median(np.abs(roll_err)) < 0.25 and np.max(np.abs(roll_err)) < 0.6
