"""The depth uncertainty head: its loss, its 3D confidence in the score, old weights, and fine-tuning onto it."""

import dataclasses

import numpy as np
import pytest
import torch

from detector.config import ModelConfig
from detector.decode import Decoder
from detector.heads import DEPTH_LOG_B_PRIOR_BIAS, regression_heads
from detector.losses import laplace_nll
from detector.model import CenterNet3D
from detector.train import init_from
from geomono.errors import DetectorError

TINY = ModelConfig(stem_channels=8, stage_channels=(8, 8, 16, 16), neck_channels=8, head_channels=8)


def test_laplace_nll_is_smallest_at_the_mean_absolute_error():
    rng = np.random.default_rng(0)
    err = torch.tensor(rng.laplace(0.0, 0.04, size=(1, 4000, 1)), dtype=torch.float32)
    mask = torch.ones(1, 4000)
    grid = np.linspace(np.log(0.005), np.log(0.3), 400)
    losses = [float(laplace_nll(torch.full_like(err, g), err, mask)) for g in grid]
    best = np.exp(grid[int(np.argmin(losses))])
    assert best == pytest.approx(float(err.abs().mean()), rel=0.02)
    # Masked-out objects do not count.
    mask2 = mask.clone()
    mask2[0, 2000:] = 0
    err2 = err.clone()
    err2[0, 2000:] = 100.0
    assert float(laplace_nll(torch.zeros_like(err), err2, mask2)) == pytest.approx(
        float(laplace_nll(torch.zeros_like(err[:, :2000]), err[:, :2000], mask[:, :2000])), rel=1e-5
    )


def test_score_is_the_heat_times_the_depth_confidence():
    torch.manual_seed(0)
    model = CenterNet3D(TINY).eval()
    K = torch.tensor([[[180.0, 0, 64], [0, 180.0, 32], [0, 0, 1]]])
    with torch.no_grad():
        out = model(torch.randn(1, 3, 64, 128))
        d = Decoder(TINY)(out, K)
    sigma = d["depth_sigma_m"]
    assert torch.all(sigma > 0)
    # A fresh head predicts the prior: 5 % of the depth (up to the tiny random weights).
    prior = torch.full_like(sigma, float(np.exp(DEPTH_LOG_B_PRIOR_BIAS)))
    assert torch.allclose(sigma / d["location_m"][..., 2], prior, rtol=0.05)
    assert torch.allclose(d["score"], d["heat_score"] * torch.exp(-sigma))


def test_weights_without_the_head_load_as_before():
    old = {k: v for k, v in TINY.to_dict().items() if k != "depth_uncertainty"}
    cfg = ModelConfig.from_dict(old)
    assert cfg.depth_uncertainty is False
    assert "depth_log_b" not in regression_heads(cfg)
    model = CenterNet3D(cfg).eval()
    K = torch.tensor([[[180.0, 0, 64], [0, 180.0, 32], [0, 0, 1]]])
    with torch.no_grad():
        d = Decoder(cfg)(model(torch.randn(1, 3, 64, 128)), K)
    assert torch.equal(d["score"], d["heat_score"])
    assert torch.all(d["depth_sigma_m"] == 0)


def test_fine_tuning_extends_the_regression_conv_and_keeps_every_trained_channel():
    torch.manual_seed(1)
    old = CenterNet3D(dataclasses.replace(TINY, depth_uncertainty=False))
    torch.manual_seed(2)
    new = CenterNet3D(TINY)
    fresh = {k: v.clone() for k, v in new.state_dict().items()}
    extended = init_from(new, old.state_dict(), "old.pt")
    assert extended == ["heads.reg.2.weight", "heads.reg.2.bias"]
    n_old = sum(regression_heads(old.cfg).values())
    for k, v in new.state_dict().items():
        src = old.state_dict()[k]
        if k in extended:
            assert torch.equal(v[:n_old], src)
            assert torch.equal(v[n_old:], fresh[k][n_old:])  # the new channel keeps its initialisation
        else:
            assert torch.equal(v, src), k
    x = torch.randn(1, 3, 64, 128)
    old.eval()
    new.eval()
    with torch.no_grad():
        a, b = old(x), new(x)
    for name in a:
        assert torch.allclose(a[name], b[name]), name


def test_fine_tuning_from_another_architecture_is_an_error():
    other = CenterNet3D(dataclasses.replace(TINY, head_channels=16))
    with pytest.raises(DetectorError, match="other.pt: heads"):
        init_from(CenterNet3D(TINY), other.state_dict(), "other.pt")


def test_threshold_asks_the_heatmap_and_the_score_ranks():
    from detector.decode import detections_from_decoded

    k = 3
    decoded = {
        "heat_score": np.array([0.9, 0.5, 0.1], np.float32),
        "score": np.array([0.2, 0.4, 0.09], np.float32),  # a far box: high heat, low 3D confidence
        "class_id": np.zeros(k, np.int64),
        "location_m": np.array([[0.0, 1.5, 50.0], [1.0, 1.5, 10.0], [2.0, 1.5, 5.0]], np.float32),
        "dims_m": np.tile(np.array([1.5, 1.6, 3.9], np.float32), (k, 1)),
        "rotation_y_rad": np.zeros(k, np.float32),
        "box2d_px": np.tile(np.array([10.0, 10.0, 50.0, 40.0], np.float32), (k, 1)),
    }
    dets = detections_from_decoded(decoded, ("Car",), lambda b: b, np.zeros(3), (100, 100), 0.3)
    assert [d.location_m[2] for d in dets] == [50.0, 10.0]
    assert [d.score for d in dets] == pytest.approx([0.2, 0.4])


def test_a_negative_box_extent_decodes_to_an_empty_box_at_its_centre():
    # the box head's distances are not constrained to be positive; a label file never gets left > right
    from detector.decode import detections_from_decoded

    decoded = {
        "heat_score": np.array([0.9, 0.9], np.float32),
        "score": np.array([0.5, 0.5], np.float32),
        "class_id": np.zeros(2, np.int64),
        "location_m": np.array([[0.0, 1.5, 50.0], [1.0, 1.5, 10.0]], np.float32),
        "dims_m": np.tile(np.array([1.5, 1.6, 3.9], np.float32), (2, 1)),
        "rotation_y_rad": np.zeros(2, np.float32),
        "box2d_px": np.array([[31.0, 20.0, 29.0, 19.0], [10.0, 10.0, 50.0, 40.0]], np.float32),
    }
    dets = detections_from_decoded(decoded, ("Car",), lambda b: b, np.zeros(3), (100, 100), 0.3)
    assert dets[0].box2d_px == pytest.approx((30.0, 19.5, 30.0, 19.5))
    assert dets[1].box2d_px == pytest.approx((10.0, 10.0, 50.0, 40.0))  # a proper box is left as it is
