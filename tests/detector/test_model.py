import math

import pytest
import torch

from detector.config import ModelConfig
from detector.heads import HEATMAP_PRIOR_BIAS, head_spec
from detector.model import CenterNet3D, count_macs, count_parameters


def test_heads_follow_the_spec_at_stride_4():
    cfg = ModelConfig()
    model = CenterNet3D(cfg).eval()
    with torch.no_grad():
        out = model(torch.zeros(2, 3, 96, 224))
    spec = head_spec(cfg)
    assert set(out) == set(spec)
    for name, ch in spec.items():
        assert out[name].shape == (2, ch, 24, 56), name


def test_size_is_small():
    model = CenterNet3D()
    n = count_parameters(model)
    assert 0.5e6 < n < 3e6
    macs = count_macs(model, 192, 640)
    assert 0.3e9 < macs < 2e9


def test_heatmap_starts_at_the_prior():
    # CenterNet (Zhou et al. 2019, sec. 4) starts every heatmap cell at p = 0.1 through the last layer's bias.
    assert 1 / (1 + math.exp(-HEATMAP_PRIOR_BIAS)) == pytest.approx(0.1, abs=1e-3)
    torch.manual_seed(0)
    model = CenterNet3D().eval()
    bias = model.heads.cls[-1].bias
    assert torch.equal(bias, torch.full_like(bias, HEATMAP_PRIOR_BIAS))
    x = torch.randn(1, 3, 64, 64, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        heat = torch.sigmoid(model(x)["heatmap"])
    # The last layer's random weights move the mean heat off sigmoid(bias) by a seed spread of 0.0008 (0.8 %,
    # seeds 0-11); 5 % leaves six of those and still rejects a heatmap that does not start at the prior (a
    # default zero bias gives 0.5, a bias of -2 gives 0.12). The bias itself is checked exactly above.
    assert float(heat.mean()) == pytest.approx(1 / (1 + math.exp(-HEATMAP_PRIOR_BIAS)), rel=0.05)
