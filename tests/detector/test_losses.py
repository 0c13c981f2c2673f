"""The training objective: focal loss, Laplace NLL and the detection loss, against values worked by hand."""

import math

import numpy as np
import pytest
import torch

from detector import encoding as enc
from detector.config import LossConfig, ModelConfig
from detector.losses import detection_loss, focal_loss, laplace_nll


def _logit(p):
    return math.log(p / (1 - p))


def _focal_by_hand(p, t, alpha=2.0, beta=4.0):
    """CenterNet eq. 1 by cell: ``-log(p)(1-p)^a`` at a peak, ``-log(1-p) p^a (1-t)^b`` elsewhere, over the peaks."""
    total, n = 0.0, 0
    for pi, ti in zip(p, t):
        if ti == 1.0:
            total += -math.log(pi) * (1 - pi) ** alpha
            n += 1
        else:
            total += -math.log(1 - pi) * pi**alpha * (1 - ti) ** beta
    return total / max(n, 1)


def test_focal_loss_matches_centernet_by_hand():
    # guards the sign and the weights of each term: a "pos - neg" or a missing (1 - t)^beta changed nothing that
    # was tested
    p = [0.8, 0.3, 0.1, 0.6, 0.95]
    t = [1.0, 0.5, 0.0, 0.9, 1.0]
    logits = torch.tensor([_logit(x) for x in p], dtype=torch.float32).reshape(1, 1, 1, 5)
    target = torch.tensor(t, dtype=torch.float32).reshape(1, 1, 1, 5)
    expected = (
        -math.log(0.8) * 0.2**2
        - math.log(0.7) * 0.3**2 * 0.5**4
        - math.log(0.9) * 0.1**2 * 1.0**4
        - math.log(0.4) * 0.6**2 * 0.1**4
        - math.log(0.95) * 0.05**2
    ) / 2  # two peaks
    assert expected == pytest.approx(_focal_by_hand(p, t))
    assert float(focal_loss(logits, target)) == pytest.approx(expected, rel=1e-5)
    # other exponents are passed through
    assert float(focal_loss(logits, target, alpha=1.0, beta=2.0)) == pytest.approx(
        _focal_by_hand(p, t, 1.0, 2.0), rel=1e-5
    )
    # no peak at all: the sum over the negatives, not divided by zero
    t0 = [0.0, 0.5, 0.0, 0.9, 0.2]
    target0 = torch.tensor(t0, dtype=torch.float32).reshape(1, 1, 1, 5)
    assert float(focal_loss(logits, target0)) == pytest.approx(_focal_by_hand(p, t0), rel=1e-5)


def test_focal_loss_is_normalised_by_the_peaks_of_the_whole_batch():
    # the mean over objects, not over cells or images: one more image of background does not dilute it
    logits = torch.full((2, 3, 4, 5), _logit(0.2))
    target = torch.zeros(2, 3, 4, 5)
    target[0, 1, 2, 3] = 1.0
    target[1, 0, 0, 0] = 1.0
    p, t = [0.2] * target.numel(), target.reshape(-1).tolist()
    assert float(focal_loss(logits, target)) == pytest.approx(_focal_by_hand(p, t), rel=1e-5)
    one = float(focal_loss(logits[:1], target[:1]))
    assert one == pytest.approx(_focal_by_hand(p[:60], t[:60]), rel=1e-5)


def test_focal_loss_is_never_negative():
    # each term is a -log of a probability times a non-negative weight
    heat = np.zeros((3, 12, 20), np.float32)
    for c, (u, v, r) in enumerate([(4, 5, 2), (15, 3, 3), (10, 9, 1)]):
        enc.draw_gaussian(heat[c], (u, v), r)
    target = torch.from_numpy(heat)[None].expand(4, -1, -1, -1)
    for scale in (0.1, 1.0, 5.0, 30.0):
        assert float(focal_loss(scale * torch.randn(4, 3, 12, 20), target)) >= 0.0
    assert float(focal_loss(torch.full((1, 3, 12, 20), 50.0), target[:1])) >= 0.0
    assert float(focal_loss(torch.full((1, 3, 12, 20), -50.0), target[:1])) >= 0.0


def test_focal_loss_is_lowest_when_the_prediction_is_the_target():
    # a hard target: predicting it exactly costs (almost) nothing and any one-cell mistake costs more
    target = torch.zeros(1, 2, 4, 6)
    target[0, 0, 1, 2] = 1.0
    target[0, 1, 3, 5] = 1.0
    exact = torch.where(target == 1, 20.0, -20.0)
    best = float(focal_loss(exact, target))
    assert 0.0 <= best < 1e-6
    for idx in [(0, 0, 1, 2), (0, 1, 3, 5), (0, 0, 0, 0), (0, 1, 1, 2)]:
        for value in (-20.0, -2.0, 0.0, 2.0, 20.0):
            if value == float(exact[idx]):
                continue
            wrong = exact.clone()
            wrong[idx] = value
            assert float(focal_loss(wrong, target)) > best + 1e-4, (idx, value)


def test_focal_loss_reduces_the_penalty_near_a_peak():
    # a soft Gaussian target: a false positive beside a peak costs (1 - t)^4 of what it costs far from one, and
    # the best prediction is still the peak alone (the loss pulls every non-peak cell towards 0, not to t)
    heat = np.zeros((1, 9, 9), np.float32)
    enc.draw_gaussian(heat[0], (4, 4), 2)
    target = torch.from_numpy(heat)[None]
    base = torch.where(target == 1, 20.0, -20.0)
    near, far = base.clone(), base.clone()
    near[0, 0, 4, 5] = 0.0  # p = 0.5 one cell from the peak
    far[0, 0, 0, 8] = 0.0  # p = 0.5 outside the splat
    b, n, f = (float(focal_loss(x, target)) for x in (base, near, far))
    t = float(heat[0, 4, 5])
    assert 0 < t < 1
    assert f - b == pytest.approx(-math.log(0.5) * 0.25, rel=1e-4)
    assert n - b == pytest.approx(-math.log(0.5) * 0.25 * (1 - t) ** 4, rel=1e-4)
    as_target = torch.logit(target.clamp(1e-4, 1 - 1e-4))
    assert float(focal_loss(as_target, target)) > b


def test_focal_loss_gradient_pushes_peaks_up_and_background_down():
    # the direction training moves each cell: a sign error on either term reverses it
    target = torch.tensor([[[[1.0, 0.6, 0.0]]]])
    logits = torch.zeros(1, 1, 1, 3, requires_grad=True)
    focal_loss(logits, target).backward()
    g = logits.grad.reshape(-1)
    assert g[0] < 0 and g[1] > 0 and g[2] > 0
    assert g[2] > g[1]  # the cell far from the peak is pushed down harder


def test_laplace_nll_matches_by_hand():
    # |e| / b + log b per real object, averaged over the real objects only
    log_b = torch.tensor([[[math.log(0.5)], [0.0], [math.log(2.0)], [3.0]]])
    error = torch.tensor([[[0.2], [-0.3], [1.0], [100.0]]])
    mask = torch.tensor([[1.0, 1.0, 1.0, 0.0]])
    expected = ((0.2 / 0.5 + math.log(0.5)) + (0.3 / 1.0 + 0.0) + (1.0 / 2.0 + math.log(2.0))) / 3
    assert float(laplace_nll(log_b, error, mask)) == pytest.approx(expected, rel=1e-6)
    assert float(laplace_nll(log_b, error, torch.zeros(1, 4))) == 0.0  # no object: 0, not NaN


# ---------------------------------------------------------------------------------------------- detection_loss
H, W, NB = 2, 3, 2
CELL = (1, 2)  # (v, u) of the one object: flat index v * W + u = 5
WEIGHTS = LossConfig(
    weight_heatmap=1.5,
    weight_offset=2.0,
    weight_depth=3.0,
    weight_dims=0.5,
    weight_orientation=0.7,
    weight_box2d=0.25,
    weight_depth_uncertainty=0.3,
)


def _outputs_and_batch():
    """One image, two target slots (slot 1 masked out, with wild targets), raw heads zero but at the object."""
    cfg = ModelConfig(num_bins=NB)
    C = len(cfg.classes)
    out = {
        "heatmap": torch.full((1, C, H, W), -3.0),
        "offset": torch.zeros(1, 2, H, W),
        "depth": torch.zeros(1, 1, H, W),
        "depth_log_b": torch.zeros(1, 1, H, W),
        "dims": torch.zeros(1, 3, H, W),
        "box2d": torch.zeros(1, 4, H, W),
        "orient_sincos": torch.zeros(1, 2, H, W),
        "orient_bins": torch.zeros(1, 4 * NB, H, W),
    }
    v, u = CELL
    out["depth_log_b"][0, 0, v, u] = math.log(0.5)
    out["orient_bins"][0, 1, v, u] = 2.0  # bin 0: "in" logit 2, "out" logit 0
    heat = torch.zeros(1, C, H, W)
    heat[0, 0, v, u] = 1.0
    heat[0, 0, 0, 0] = 0.5
    batch = {
        "heatmap": heat,
        "index": torch.tensor([[v * W + u, 0]]),
        "mask": torch.tensor([[1.0, 0.0]]),
        "offset": torch.tensor([[[0.3, 0.6], [50.0, 50.0]]]),
        "depth": torch.tensor([[[1.2], [50.0]]]),
        "dims": torch.tensor([[[0.1, -0.2, 0.3], [50.0, 50.0, 50.0]]]),
        "box2d": torch.tensor([[[1.0, 2.0, 3.0, 4.0], [50.0, 50.0, 50.0, 50.0]]]),
        "sincos": torch.tensor([[[0.6, 0.8], [50.0, 50.0]]]),
        "bin_in": torch.tensor([[[1.0, 0.0], [1.0, 1.0]]]),
        "bin_resid": torch.tensor([[[[0.6, 0.8], [0.1, 0.2]], [[50.0, 50.0], [50.0, 50.0]]]]),
    }
    return cfg, out, batch


def test_detection_loss_parts_match_by_hand():
    # every part: its weight times the mean L1 (or NLL, or focal loss) over the one real object's cell; the
    # masked-out slot's wild targets count for nothing
    cfg, out, batch = _outputs_and_batch()
    total, parts = detection_loss(out, batch, cfg, WEIGHTS)
    p_peak, p_soft, p_bg = (1 / (1 + math.exp(3.0)),) * 3
    n_cells = out["heatmap"].numel()
    focal = (
        -math.log(p_peak) * (1 - p_peak) ** 2
        - math.log(1 - p_soft) * p_soft**2 * 0.5**4
        - (n_cells - 2) * math.log(1 - p_bg) * p_bg**2
    )
    bin_cls = (math.log(1 + math.exp(-2.0)) + math.log(2.0)) / 2  # bin 0 "in" at logit 2; bin 1 "out" at 50/50
    expected = {
        "heatmap": 1.5 * focal,
        "offset": 2.0 * (0.3 + 0.6) / 2,
        "depth": 3.0 * 1.2,
        "depth_unc": 0.3 * (1.2 / 0.5 + math.log(0.5)),
        "dims": 0.5 * (0.1 + 0.2 + 0.3) / 3,
        "box2d": 0.25 * (1 + 2 + 3 + 4) / 4,
        "sincos": 0.7 * (0.6 + 0.8) / 2,
        "multibin": 0.7 * (bin_cls + (0.6 + 0.8) / 2),  # the residual of the bin holding the angle only
    }
    assert set(parts) == set(expected)
    for name, value in expected.items():
        assert parts[name] == pytest.approx(value, rel=1e-5), name
    assert float(total) == pytest.approx(sum(expected.values()), rel=1e-5)


HEAD_PARTS = {
    "heatmap": {"heatmap"},
    "offset": {"offset"},
    "depth": {"depth", "depth_unc"},  # the uncertainty's error is the depth head's
    "depth_log_b": {"depth_unc"},
    "dims": {"dims"},
    "box2d": {"box2d"},
    "orient_sincos": {"sincos"},
    "orient_bins": {"multibin"},
}


@pytest.mark.parametrize("head", sorted(HEAD_PARTS))
def test_each_head_moves_its_own_part_of_the_loss_only(head):
    # a part computed from the wrong head (or from another cell than the object's) trains the wrong output
    cfg, out, batch = _outputs_and_batch()
    _, before = detection_loss(out, batch, cfg, WEIGHTS)
    v, u = CELL
    moved = {k: t.clone() for k, t in out.items()}
    moved[head][0, :, v, u] += 0.37
    _, after = detection_loss(moved, batch, cfg, WEIGHTS)
    changed = {k for k in before if after[k] != pytest.approx(before[k], rel=1e-6, abs=1e-9)}
    assert changed == HEAD_PARTS[head]
    # the same change at the masked-out slot's cell: only the heatmap's term sees it
    elsewhere = {k: t.clone() for k, t in out.items()}
    elsewhere[head][0, :, 0, 0] += 0.37
    _, after = detection_loss(elsewhere, batch, cfg, WEIGHTS)
    changed = {k for k in before if after[k] != pytest.approx(before[k], rel=1e-6, abs=1e-9)}
    assert changed == ({"heatmap"} if head == "heatmap" else set())


def test_depth_uncertainty_does_not_pull_the_depth_output():
    # the Laplace NLL takes the depth error detached (MonoDLE): the depth head's gradient is its L1 term's alone
    cfg, out, batch = _outputs_and_batch()
    out = {k: t.requires_grad_(True) for k, t in out.items()}
    total, _ = detection_loss(out, batch, cfg, WEIGHTS)
    total.backward()
    v, u = CELL
    assert float(out["depth"].grad[0, 0, v, u]) == pytest.approx(-3.0)  # d/dx of 3 |x - 1.2| at x = 0
    # and the scale head is pulled towards b = |error| = 1.2: d/dlog_b (|e| e^-log_b + log_b) = 1 - |e| / b
    assert float(out["depth_log_b"].grad[0, 0, v, u]) == pytest.approx(0.3 * (1 - 1.2 / 0.5), rel=1e-5)
