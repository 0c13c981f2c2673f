import math

import numpy as np
import pytest

from geomono.attitude import Attitude
from geomono.uncertainty import (
    DEFAULT_CALIBRATIONS,
    GAUSSIAN_MEDIAN_ABS_Z,
    StdCalibration,
    StdModel,
    fit_std_model,
    median_abs_z,
)


def test_std_model_applies_scale_and_floor():
    m = StdModel(2.0, 0.3)
    assert m.apply(0.2) == pytest.approx(math.hypot(0.4, 0.3))
    assert m.apply(None) is None and m.apply(float("nan")) is None
    with pytest.raises(ValueError):
        StdModel(0.0, 0.1)
    with pytest.raises(ValueError):
        StdModel(1.0, -0.1)


def test_the_array_form_is_the_scalar_one_elementwise():
    # QA (session 30): apply_array without the scale passed every test (only the benchmarks call it)
    from geomono.uncertainty import StdModel

    model = StdModel(scale=1.7, floor_rad=math.radians(0.03))
    stds = np.radians([0.0, 0.01, 0.2, 1.5])
    np.testing.assert_allclose(model.apply_array(stds), [model.apply(float(x)) for x in stds], rtol=1e-15)
    assert np.isnan(model.apply_array([math.nan]))[0]


def test_fit_recovers_a_known_scale_and_floor():
    rng = np.random.default_rng(0)
    std = rng.uniform(0.01, 0.2, 4000)
    true_sd = np.hypot(3.0 * std, 0.05)
    err = rng.normal(0.0, true_sd)
    err[:40] = rng.uniform(2.0, 5.0, 40)  # 1 % gross failures are trimmed, not fitted
    model = fit_std_model(err, std)
    assert model.scale == pytest.approx(3.0, rel=0.08)
    assert model.floor_rad == pytest.approx(0.05, rel=0.25)
    cal = np.hypot(model.scale * std, model.floor_rad)
    assert median_abs_z(err, cal) == pytest.approx(GAUSSIAN_MEDIAN_ABS_Z, abs=0.04)
    assert median_abs_z(err, std) > 1.5  # the uncalibrated stds are over-confident


def test_fit_needs_data():
    with pytest.raises(ValueError):
        fit_std_model([0.1, float("nan")], [0.1, 0.1])


def test_calibration_maps_an_attitude():
    att = Attitude(0.01, 0.02, None, 0.001, 0.002, True)
    cal = StdCalibration(pitch=StdModel(2.0, 0.0), roll=StdModel(1.0, 0.0015))
    out = cal.apply(att)
    assert (out.pitch_rad, out.roll_rad) == (att.pitch_rad, att.roll_rad)
    assert out.pitch_std_rad == pytest.approx(0.002)
    assert out.roll_std_rad == pytest.approx(0.0025)
    assert set(DEFAULT_CALIBRATIONS) == {"classical", "learned"}


def test_an_infinite_std_stays_infinite_through_the_calibration():
    import math

    from geomono.uncertainty import StdModel

    m = StdModel(scale=2.0, floor_rad=0.01)
    assert m.apply(math.inf) == math.inf and m.apply(None) is None and m.apply(math.nan) is None
    assert m.apply(0.03) == math.hypot(0.06, 0.01)
