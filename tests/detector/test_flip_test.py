"""Mirror averaging at test time: the unmirror rules invert the encodings, and the averaged detector is
exactly mirror-equivariant (a mirrored image gives the mirrored boxes)."""

import math

import numpy as np
import pytest
import torch

from detector import encoding as enc
from detector.config import ModelConfig
from detector.decode import Decoder
from detector.model import MIRROR_INVARIANT_HEADS, UNMIRROR_RULES, CenterNet3D, FlipAveraged, unmirror_outputs

TINY = ModelConfig(stem_channels=8, stage_channels=(8, 8, 16, 16), neck_channels=8, head_channels=8)


def _maps(code: np.ndarray) -> torch.Tensor:
    """(N, C) codes -> (1, C, 1, N) maps, one cell per code."""
    return torch.from_numpy(code.T[None, :, None, :].astype(np.float32))


def _codes(maps: torch.Tensor) -> np.ndarray:
    return maps[0, :, 0, :].numpy().T


def test_unmirror_rules_invert_each_encoding():
    rng = np.random.default_rng(0)
    alpha = rng.uniform(-math.pi, math.pi, 200)
    mirrored = enc.wrap(math.pi - alpha)
    got = _codes(enc.unmirror_sincos(_maps(enc.encode_sincos(mirrored))))
    assert np.allclose(got, enc.encode_sincos(alpha), atol=1e-6)

    for num_bins in (2, 4):

        def code(a, num_bins=num_bins):
            in_bin, resid = enc.encode_multibin(a, num_bins)
            logits = np.stack([1 - in_bin, in_bin], axis=-1).reshape(len(a), -1)
            return np.concatenate([logits, resid.reshape(len(a), -1)], axis=1)

        got = _codes(enc.unmirror_multibin(_maps(code(mirrored)), num_bins))
        assert np.allclose(got, code(alpha), atol=1e-6), num_bins
        assert np.allclose(enc.wrap(enc.decode_multibin(got, num_bins) - alpha), 0, atol=1e-5)

    # Keypoints and 2D boxes of a 640 px wide input (stride 4), mirrored by u' = W - 1 - u.
    W, stride = 640, 4
    uv = np.stack([rng.uniform(0, W - 1, 300), rng.uniform(0, 191, 300)], axis=1)
    box = np.concatenate([uv - rng.uniform(2, 40, (300, 2)), uv + rng.uniform(2, 40, (300, 2))], axis=1)
    cell, offset = enc.encode_keypoint(uv, stride)
    uv_m = np.stack([W - 1 - uv[:, 0], uv[:, 1]], axis=1)
    box_m = np.stack([W - 1 - box[:, 2], box[:, 1], W - 1 - box[:, 0], box[:, 3]], axis=1)
    cell_m, offset_m = enc.encode_keypoint(uv_m, stride)
    # every mirrored point lands in the mirrored cell (floor(u / stride) put a quarter of them one cell over)
    assert np.array_equal(cell_m[:, 0], W // stride - 1 - cell[:, 0])
    assert np.array_equal(cell_m[:, 1], cell[:, 1])
    got = _codes(enc.unmirror_offset(_maps(offset_m), stride))
    assert np.allclose(got, offset, atol=1e-5)
    assert np.allclose(enc.decode_keypoint(cell, offset, stride), uv, atol=1e-9)
    got = _codes(enc.unmirror_box2d(_maps(enc.encode_box2d(box_m, uv_m, stride))))
    assert np.allclose(got, enc.encode_box2d(box, uv, stride), atol=1e-4)


def test_weights_before_the_symmetric_cell_rule_decode_by_their_own_rule():
    # Weights files without ``keypoint_shift_px`` were trained with floor(u / stride): they load with shift 0 and
    # decode as trained (the review of session 28: decoded by the new rule, stage 6 lost 2.4 AP3D@0.7 moderate)
    from detector.infer import default_weights_path, load_checkpoint

    assert ModelConfig().keypoint_shift_px == 0.5
    old = ModelConfig.from_dict({k: v for k, v in ModelConfig().to_dict().items() if k != "keypoint_shift_px"})
    assert old.keypoint_shift_px == 0.0
    assert load_checkpoint(default_weights_path())["model_cfg"]["keypoint_shift_px"] == 0.5
    rng = np.random.default_rng(1)
    W, stride = 640, 4
    uv = np.stack([rng.uniform(0, W - 1, 300), rng.uniform(0, 191, 300)], axis=1)
    for shift in (0.0, 0.5):
        cell, offset = enc.encode_keypoint(uv, stride, shift)
        assert np.allclose(enc.decode_keypoint(cell, offset, stride, shift), uv, atol=1e-9)
        cell_m, offset_m = enc.encode_keypoint(np.stack([W - 1 - uv[:, 0], uv[:, 1]], axis=1), stride, shift)
        same = cell_m[:, 0] == W // stride - 1 - cell[:, 0]
        assert same.all() if shift else 0.5 < same.mean() < 1.0  # the old rule: a quarter one cell over
        got = _codes(enc.unmirror_offset(_maps(offset_m), stride, shift))
        assert np.allclose(got[same], offset[same], atol=1e-5)
    with pytest.raises(ValueError, match="keypoint_shift_px"):
        ModelConfig(keypoint_shift_px=0.25)


def _random_model(seed: int = 0) -> CenterNet3D:
    torch.manual_seed(seed)
    model = CenterNet3D(TINY).eval()
    with torch.no_grad():  # spread the outputs so that peaks and bins are distinct
        model.heads.reg[-1].weight.normal_(0, 0.3)
        model.heads.cls[-1].weight.normal_(0, 0.3)
    return model


def test_averaged_heads_are_mirror_equivariant():
    model = FlipAveraged(_random_model())
    x = torch.randn(1, 3, 64, 128, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        direct, of_mirror = model(x), model(torch.flip(x, dims=[3]))
    assert set(direct) == set(UNMIRROR_RULES) | MIRROR_INVARIANT_HEADS
    back = unmirror_outputs(of_mirror, TINY)
    for name in direct:
        assert torch.allclose(back[name], direct[name], atol=1e-5), name
    # The single network is not (random weights): averaging is what makes it so.
    with torch.no_grad():
        plain, plain_m = model.model(x), model.model(torch.flip(x, dims=[3]))
    assert not torch.allclose(torch.flip(plain_m["depth"], dims=[3]), plain["depth"], atol=1e-3)


def test_mirrored_image_gives_the_mirrored_boxes():
    model = FlipAveraged(_random_model(2))
    decoder = Decoder(TINY)
    h, w = 64, 128
    x = torch.randn(1, 3, h, w, generator=torch.Generator().manual_seed(3))
    fx, cx, cy = 120.0, 57.3, 30.2
    K = torch.tensor([[[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]]])
    K_m = torch.tensor([[[fx, 0.0, w - 1 - cx], [0.0, fx, cy], [0.0, 0.0, 1.0]]])
    with torch.no_grad():
        d = {k: v[0].numpy() for k, v in decoder(model(x), K).items()}
        m = {k: v[0].numpy() for k, v in decoder(model(torch.flip(x, dims=[3])), K_m).items()}
    n = 10  # the strongest peaks (top-k order by the heatmap); their heat is distinct
    assert np.all(np.diff(d["heat_score"][: n + 1]) < -1e-6)
    assert np.allclose(m["heat_score"][:n], d["heat_score"][:n], atol=1e-7)
    assert np.allclose(m["score"][:n], d["score"][:n], atol=1e-6)
    assert np.array_equal(m["class_id"][:n], d["class_id"][:n])
    loc, loc_m = d["location_m"][:n], m["location_m"][:n]
    assert np.allclose(loc_m[:, 0], -loc[:, 0], atol=1e-3 * np.abs(loc[:, 2]).max())
    assert np.allclose(loc_m[:, 1:], loc[:, 1:], rtol=1e-4, atol=1e-4)
    assert np.allclose(m["dims_m"][:n], d["dims_m"][:n], rtol=1e-5)
    assert np.allclose(enc.wrap(m["rotation_y_rad"][:n] - (math.pi - d["rotation_y_rad"][:n])), 0, atol=1e-4)
    box, box_m = d["box2d_px"][:n], m["box2d_px"][:n]
    assert np.allclose(box_m[:, [0, 2]], w - 1 - box[:, [2, 0]], atol=1e-3)
    assert np.allclose(box_m[:, [1, 3]], box[:, [1, 3]], atol=1e-3)


def test_a_head_without_a_mirror_rule_is_an_error():
    class Extra(torch.nn.Module):
        cfg = TINY

        def forward(self, image):
            return {"heatmap": image[:, :1], "mystery": image[:, :1]}

    with pytest.raises(ValueError, match="mystery"):
        FlipAveraged(Extra())(torch.zeros(1, 3, 8, 8))
