"""Encode then decode: targets written into fake head outputs must decode to the labelled objects."""

import math

import numpy as np
import pytest
import torch

from detector import encoding as enc
from detector.config import ModelConfig
from detector.decode import Decoder
from detector.targets import NetObject, build_targets

K = np.array([[360.0, 0.0, 320.0], [0.0, 358.0, 95.0], [0.0, 0.0, 1.0]])


def _objects(rng, n=6):
    out = []
    for _ in range(n):
        cls = int(rng.integers(0, 3))
        loc = np.array([rng.uniform(-8, 8), rng.uniform(1.2, 1.9), rng.uniform(8, 50)])
        dims = np.array(ModelConfig().dim_means_m[cls]) * rng.uniform(0.8, 1.2, 3)
        ry = rng.uniform(-math.pi, math.pi)
        uv = enc.projected_center(loc, dims[0], K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        box = np.array([uv[0] - 20, uv[1] - 15, uv[0] + 25, uv[1] + 12])
        out.append(NetObject(cls, loc, dims, ry, box))
    return out


def _fake_outputs(t, cfg, h, w):
    """Raw head maps that hold each target's encoding at its cell, and a confident peak."""
    outs = {
        "heatmap": torch.full((1, len(cfg.classes), h, w), -10.0),
        "offset": torch.zeros(1, 2, h, w),
        "depth": torch.zeros(1, 1, h, w),
        "dims": torch.zeros(1, 3, h, w),
        "orient_sincos": torch.zeros(1, 2, h, w),
        "orient_bins": torch.zeros(1, 4 * cfg.num_bins, h, w),
        "box2d": torch.zeros(1, 4, h, w),
    }
    nb = cfg.num_bins
    for k in np.nonzero(t["mask"])[0]:
        iv, iu = divmod(int(t["index"][k]), w)
        outs["heatmap"][0, t["class_id"][k], iv, iu] = 10.0
        outs["offset"][0, :, iv, iu] = torch.from_numpy(t["offset"][k])
        outs["depth"][0, :, iv, iu] = torch.from_numpy(t["depth"][k])
        outs["dims"][0, :, iv, iu] = torch.from_numpy(t["dims"][k])
        outs["orient_sincos"][0, :, iv, iu] = torch.from_numpy(t["sincos"][k])
        logits = np.stack([1 - t["bin_in"][k], t["bin_in"][k]], axis=1).reshape(-1) * 5.0
        outs["orient_bins"][0, : 2 * nb, iv, iu] = torch.from_numpy(logits.astype(np.float32))
        outs["orient_bins"][0, 2 * nb :, iv, iu] = torch.from_numpy(t["bin_resid"][k].reshape(-1))
        outs["box2d"][0, :, iv, iu] = torch.from_numpy(t["box2d"][k])
    return outs


def test_projected_center_is_the_projection_of_the_boxs_3d_centre():
    # QA (session 30): the centre taken h/2 below the bottom instead of above (in both directions) passed every
    # detector test; here the centre comes from the box's corners
    from geomono.boxes import box_corners

    fx, fy, cx, cy = 721.5, 710.0, 609.6, 172.9
    loc, dims = np.array([2.4, 1.71, 16.7]), np.array([1.65, 1.67, 3.64])  # bottom centre; (h, w, l)
    centre = box_corners(dims, loc, 0.9).mean(axis=0)
    uv = enc.projected_center(loc, dims[0], fx, fy, cx, cy)
    np.testing.assert_allclose(uv, [fx * centre[0] / centre[2] + cx, fy * centre[1] / centre[2] + cy], atol=1e-9)
    np.testing.assert_allclose(enc.location_from_center(uv, loc[2], dims[0], fx, fy, cx, cy), loc, atol=1e-9)


def test_more_objects_asked_than_the_heatmap_has_cells_decodes_them_all():
    # QA (session 26): a weights file whose max_objects exceeded the cells crashed topk with a traceback
    cfg = ModelConfig(max_objects=10_000)
    rng = np.random.default_rng(3)
    h, w = 4, 8
    t = build_targets(_objects(rng)[:1], K, h, w, cfg)
    dec = Decoder(cfg)(_fake_outputs(t, cfg, h, w), torch.from_numpy(K[None].astype(np.float32)))
    assert dec["score"].shape[1] == len(cfg.classes) * h * w


@pytest.mark.parametrize("orientation", ["multibin", "sincos"])
def test_targets_decode_back_to_objects(orientation):
    cfg = ModelConfig(orientation=orientation)
    rng = np.random.default_rng(3)
    objs = _objects(rng)
    h, w = 48, 160
    t = build_targets(objs, K, h, w, cfg)
    assert t["mask"].sum() == len(objs)
    assert np.isclose(t["heatmap"].max(), 1.0)
    dec = Decoder(cfg)(_fake_outputs(t, cfg, h, w), torch.from_numpy(K[None].astype(np.float32)))
    n = len(objs)
    assert torch.all(dec["score"][0, :n] > 0.99) and torch.all(dec["score"][0, n:] < 0.01)
    for i in range(n):
        loc = dec["location_m"][0, i].double().numpy()
        match = min(objs, key=lambda o: np.linalg.norm(o.location_m - loc))
        assert np.allclose(loc, match.location_m, atol=2e-3 * match.location_m[2])
        assert np.allclose(dec["dims_m"][0, i].numpy(), match.dims_m, rtol=1e-4)
        assert abs(enc.wrap(float(dec["rotation_y_rad"][0, i]) - match.rotation_y_rad)) < 1e-3
        assert int(dec["class_id"][0, i]) == match.class_id
        uv = enc.projected_center(match.location_m, match.dims_m[0], K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        assert np.allclose(dec["center_px"][0, i].numpy(), uv, atol=1e-3)
        assert np.allclose(dec["box2d_px"][0, i].numpy(), match.box2d_px, atol=1e-3)


def test_the_observation_angle_is_the_kitti_devkits_and_the_targets_carry_it():
    # alpha = ry - atan2(x, z) (KITTI devkit's readme): an error made the same way in the encoding and its inverse
    # (alpha = ry + atan2) passed every round trip (a review, session 34); here the values are written out
    assert enc.alpha_from_rotation_y(0.3, 2.0, 20.0) == pytest.approx(0.3 - math.atan2(2.0, 20.0), abs=1e-12)
    assert enc.rotation_y_from_alpha(0.3, -4.0, 10.0) == pytest.approx(0.3 + math.atan2(-4.0, 10.0), abs=1e-12)
    assert enc.alpha_from_rotation_y(3.1, -1.0, 5.0) == pytest.approx(3.1 + math.atan2(1.0, 5.0) - 2 * math.pi)
    objs = _objects(np.random.default_rng(3))
    t = build_targets(objs, K, 48, 160, ModelConfig())
    expected = []
    for obj in objs:
        x, _, z = obj.location_m
        alpha = obj.rotation_y_rad - math.atan2(x, z)
        expected.append([math.sin(alpha), math.cos(alpha)])
    n = int(t["mask"].sum())
    assert n == len(objs)
    got = t["sincos"][:n].astype(float)
    # each target row is one object's (the rows follow build_targets' own order): sorted, the sets are equal
    np.testing.assert_allclose(got[np.lexsort(got.T)], np.array(expected)[np.lexsort(np.array(expected).T)], atol=1e-6)


def test_depth_encoding_follows_focal_length():
    # Doubling the image doubles fy and the object's apparent size: at the same depth the code must equal
    # that of an object half as far in the original image.
    z = np.array([10.0, 30.0])
    c1 = enc.encode_depth(z, 360.0, 20.0, 360.0)
    c2 = enc.encode_depth(z, 720.0, 20.0, 360.0)
    assert np.allclose(c1 - c2, math.log(2.0))
    assert np.allclose(enc.decode_depth(c2, 720.0, 20.0, 360.0), z)


def test_multibin_covers_every_angle_and_decodes():
    alpha = np.linspace(-math.pi, math.pi, 721)[:-1]
    for nb in (2, 4):
        in_bin, resid = enc.encode_multibin(alpha, nb)
        assert np.all(in_bin.sum(axis=1) >= 1)
        code = np.concatenate(
            [np.stack([1 - in_bin, in_bin], -1).reshape(len(alpha), -1), resid.reshape(len(alpha), -1)], 1
        )
        assert np.allclose(enc.wrap(enc.decode_multibin(code, nb) - alpha), 0.0, atol=1e-9)


def _iou(a, b):
    """IoU of two axis-aligned boxes ``(x0, y0, x1, y1)``."""
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


@pytest.mark.parametrize("min_overlap", [0.7, 0.5])
def test_gaussian_radius_keeps_iou(min_overlap):
    # CornerNet's three perturbations of a w x h box by r (corners shifted diagonally, every side shrunk, every
    # side grown), scored with a plain box IoU: at the returned radius each keeps IoU >= min_overlap, and the
    # binding one is at exactly min_overlap, so the radius is the largest that keeps the promise, not just any.
    for h, w in [(5, 5), (10, 30), (3, 8), (40, 12), (1.5, 2.5), (100, 100)]:
        r = enc.gaussian_radius(h, w, min_overlap)
        box = (0.0, 0.0, w, h)
        ious = [
            _iou(box, (r, r, w + r, h + r)),
            _iou(box, (r, r, w - r, h - r)),
            _iou(box, (-r, -r, w + r, h + r)),
        ]
        assert min(ious) >= min_overlap - 1e-9, (h, w, r, ious)
        assert min(ious) == pytest.approx(min_overlap, abs=1e-9), (h, w, r, ious)


def test_a_splatted_peak_decodes_once_and_its_neighbours_not():
    # QA (session 30): without the 3x3 peak suppression every cell of a Gaussian splat was a detection (594 -> 1403
    # on 30 frames, 2D AP 96 -> 72), and no test saw it
    cfg = ModelConfig()
    objs = []
    for x in (-4.0, 4.0):  # near cars, boxes of 200x180 px: splats of radius 3 cells
        loc, dims = np.array([x, 1.6, 8.0]), np.array([1.5, 1.6, 3.9])
        uv = enc.projected_center(loc, dims[0], K[0, 0], K[1, 1], K[0, 2], K[1, 2])
        objs.append(NetObject(0, loc, dims, 0.3, np.array([uv[0] - 100, uv[1] - 90, uv[0] + 100, uv[1] + 90])))
    h, w = 48, 160
    t = build_targets(objs, K, h, w, cfg)
    outs = _fake_outputs(t, cfg, h, w)
    p = np.clip(t["heatmap"], 1e-4, 1 - 1e-4)
    outs["heatmap"] = torch.from_numpy(np.log(p / (1 - p))[None])  # the splats themselves as the network's heatmap
    assert (t["heatmap"] > 0.3).sum() > 3 * len(objs)  # each splat spreads over its neighbours
    dec = Decoder(cfg)(outs, torch.from_numpy(K[None].astype(np.float32)))
    assert int((dec["heat_score"][0] > 0.3).sum()) == len(objs)


def test_targets_spread_each_object_over_its_box_in_cells_and_keep_the_nearest():
    # QA (session 30): the radius computed from the box in pixels instead of cells (6 cells for 1) and the depth
    # order reversed (the nearest dropped past max_objects) passed every test
    from detector.targets import MIN_RADIUS_CELLS

    cfg = ModelConfig()
    obj = NetObject(
        0, np.array([0.5, 1.6, 20.0]), np.array([1.5, 1.6, 3.9]), 0.2, np.array([200.0, 60.0, 300.0, 120.0])
    )
    h, w = 48, 160
    t = build_targets([obj], K, h, w, cfg)
    radius = max(MIN_RADIUS_CELLS, int(enc.gaussian_radius(60.0 / cfg.stride, 100.0 / cfg.stride)))
    rows, cols = np.nonzero(t["heatmap"][0] > 0)
    assert np.ptp(cols) + 1 == 2 * radius + 1 and np.ptp(rows) + 1 == 2 * radius + 1
    small = ModelConfig(max_objects=4)
    objs = [
        NetObject(
            0, np.array([x, 1.6, z]), np.array([1.5, 1.6, 3.9]), 0.0, np.array([10.0 + 60 * i, 40, 50 + 60 * i, 70])
        )
        for i, (x, z) in enumerate([(-6.0, 30.0), (-3.0, 12.0), (0.0, 45.0), (3.0, 9.0), (6.0, 20.0)])
    ]
    t = build_targets(objs, K, h, w, small)
    depths = sorted(enc.decode_depth(t["depth"][:, 0], K[1, 1], small.depth_ref_m, small.focal_ref_px))
    np.testing.assert_allclose(depths, [9.0, 12.0, 20.0, 30.0], rtol=1e-5)  # the farthest (45 m) is the one dropped


def test_detections_take_the_camera_offset_out_of_the_locations():
    # QA (session 30): the camera-2 offset added instead of subtracted (boxes 12 cm sideways, AP3D@0.7 34 -> 24)
    # passed every test: they compared with the same code path
    from detector.decode import detections_from_decoded

    decoded = {
        "heat_score": np.array([0.9, 0.1]),
        "score": np.array([0.8, 0.05]),
        "class_id": np.array([0, 0]),
        "location_m": np.array([[2.0, 1.5, 20.0], [0.0, 1.5, 10.0]]),
        "dims_m": np.array([[1.5, 1.6, 3.9], [1.5, 1.6, 3.9]]),
        "rotation_y_rad": np.array([0.3, 0.0]),
        "box2d_px": np.array([[10.0, 20.0, 50.0, 60.0], [0.0, 0.0, 1.0, 1.0]]),
    }
    t = np.array([0.06, -0.01, 0.002])
    (d,) = detections_from_decoded(decoded, ("Car",), lambda b: 2.0 * b, t, (1242, 375), 0.5)
    np.testing.assert_allclose(d.location_m, [1.94, 1.51, 19.998], atol=1e-12)
    assert d.alpha_rad == pytest.approx(0.3 - math.atan2(1.94, 19.998), abs=1e-12)
    assert d.box2d_px == (20.0, 40.0, 100.0, 120.0) and d.score == 0.8 and d.class_name == "Car"
