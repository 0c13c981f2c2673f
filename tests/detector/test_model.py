import torch

from detector.config import ModelConfig
from detector.heads import head_spec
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
    model = CenterNet3D().eval()
    with torch.no_grad():
        heat = torch.sigmoid(model(torch.randn(1, 3, 64, 64))["heatmap"])
    assert abs(float(heat.mean()) - 0.1) < 0.05
