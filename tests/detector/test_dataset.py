"""The network input and its K stay consistent under resize, crop and flip (real KITTI frames)."""

import math

import cv2
import numpy as np
import pytest
import torch

from detector import encoding as enc
from detector.config import InputConfig, ModelConfig
from detector.dataset import KittiDetectionDataset, apply_transform, base_transform, camera_from_calib
from geomono.boxes import box_2d_from_corners, object_corners
from geomono.camera import Intrinsics
from geomono.errors import InputError
from geomono.rectify import perturb_image, rectify_image


def test_base_transform_kitti_size():
    tf = base_transform(1242, 375, InputConfig())
    assert (tf.width, tf.height) == (640, 192)
    assert np.isclose(tf.sx, 640 / 1242) and np.isclose(tf.sy, 192 / 375)


def test_camera_offset_of_kitti_p2(kitti_object_root):
    intr, t = camera_from_calib(kitti_object_root / "calib" / "000000.txt", 1224, 370)
    # K^-1 P2[:, 3] of that file's P2 (fx 707.0493, cx 604.0814, cy 180.5066; last column 45.75831, -0.3454157,
    # 0.004981016), worked by hand: t_z = 0.004981016, t_x = (45.75831 - cx t_z) / fx, t_y = (-0.3454157 - cy t_z) / fx
    # (QA, session 30: P2[:, 3] / fx, 2.3 mm off, passed the bounds 0.04 < t_x < 0.08 of before)
    np.testing.assert_allclose(t, [0.0604617, -0.0017602, 0.004981016], atol=2e-7)
    assert 700 < intr.fx < 730


def test_transformed_image_matches_transformed_K():
    # A bright dot at a projected 3D point must land where the network K projects that point.
    rng = np.random.default_rng(0)
    intr = Intrinsics(721.5, 721.5, 609.6, 172.9, 1242, 375)
    X = np.array([[2.0, 1.0, 15.0]])
    u, v = intr.project(X)[0]
    img = np.zeros((375, 1242, 3), np.uint8)
    img[int(round(v)) - 3 : int(round(v)) + 4, int(round(u)) - 3 : int(round(u)) + 4] = 255
    ds_cfg = InputConfig()
    for flip in (False, True):
        base = base_transform(1242, 375, ds_cfg)
        s = rng.uniform(0.9, 1.1)
        from detector.dataset import InputTransform

        tf = InputTransform(base.sx * s, base.sy * s, 40, -10, 448, 192, flip)
        net, net_intr = apply_transform(img, intr, tf)
        Xf = X.copy()
        if flip:
            Xf[0, 0] = -Xf[0, 0]
        pu, pv = net_intr.project(Xf)[0]
        ys, xs = np.nonzero(net[:, :, 0] > 100)
        assert abs(xs.mean() - pu) < 0.6 and abs(ys.mean() - pv) < 0.6


def test_augmented_labels_project_onto_their_2d_boxes(kitti_object_root):
    mcfg, icfg = ModelConfig(), InputConfig()
    ds = KittiDetectionDataset(kitti_object_root, mcfg, icfg, train=True, seed=1)
    checked = flipped = 0
    for i in range(len(ds)):
        sample = ds[i]
        K = sample["K"].double().numpy()
        intr = Intrinsics.from_K(K, icfg.crop_width_px, icfg.crop_height_px)
        t = {k: v.numpy() for k, v in sample.items() if isinstance(v, torch.Tensor)}
        w = icfg.crop_width_px // mcfg.stride
        # each target decodes to a label of its frame exactly: at the label's location plus the camera offset
        # (K^-1 P2[:, 3]), mirrored with the image (x -> -x, ry -> pi - ry); the 2D test below passed without
        # the offset and with a heading off by pi (a review, session 34)
        image, _, t_cam, labels = ds.load(i)
        tf = ds.transform_for(i, image.shape[1], image.shape[0])
        flipped += tf.flip
        truth = []
        for lab in labels:
            if lab.type in mcfg.classes:
                loc_true = np.asarray(lab.location, float) + t_cam
                ry_true = float(lab.rotation_y)
                if tf.flip:
                    loc_true[0], ry_true = -loc_true[0], math.pi - ry_true
                truth.append((loc_true, ry_true))
        for k in np.nonzero(t["mask"])[0]:
            iv, iu = divmod(int(t["index"][k]), w)
            uv = enc.decode_keypoint(np.array([iu, iv], float), t["offset"][k].astype(float), mcfg.stride)
            z = enc.decode_depth(float(t["depth"][k, 0]), K[1, 1], mcfg.depth_ref_m, mcfg.focal_ref_px)
            dims = enc.decode_dims(t["dims"][k].astype(float), np.array(mcfg.dim_means_m[t["class_id"][k]]))
            loc = enc.location_from_center(uv, z, dims[0], K[0, 0], K[1, 1], K[0, 2], K[1, 2])
            ry = enc.rotation_y_from_alpha(enc.decode_sincos(t["sincos"][k].astype(float)), loc[0], loc[2])
            box = enc.decode_box2d(t["box2d"][k].astype(float), uv, mcfg.stride)
            loc_true, ry_true = min(truth, key=lambda lr: np.linalg.norm(lr[0] - loc))
            assert np.allclose(loc, loc_true, atol=1e-3), (i, loc, loc_true)  # measured 4e-6 m
            assert abs(enc.wrap(ry - ry_true)) < 1e-4, (i, ry, ry_true)
            from geomono.kitti import KittiObject

            proj = box_2d_from_corners(
                object_corners(KittiObject("Car", dimensions=dims, location=loc, rotation_y=ry)), intr
            )
            if proj is None or box[0] < 1 or box[2] > intr.width - 2 or box[1] < 1 or box[3] > intr.height - 2:
                continue  # clipped by the crop: the label's 2D box and the projection differ legitimately
            # KITTI's 2D boxes are hand-drawn around the object; the projected 3D box agrees to a few px.
            assert np.allclose(proj, box, atol=max(6.0, 0.15 * (box[3] - box[1]))), (i, proj, box)
            checked += 1
    assert checked >= 10 and flipped > 0  # mirrored samples among them


def test_2d_box_targets_are_cut_to_the_crop_as_kittis_labels_are_cut_to_their_image(kitti_object_root):
    # A truncated object's label box is its visible part (KITTI's boxes lie in [0, W - 1]); the random crop
    # truncates objects too, so their target boxes are cut to the crop, not left running past it.
    mcfg, icfg = ModelConfig(), InputConfig()
    W, H = icfg.crop_width_px, icfg.crop_height_px
    cut = 0
    for epoch in range(2):
        ds = KittiDetectionDataset(kitti_object_root, mcfg, icfg, train=True, seed=3)
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            t = {k: v.numpy() for k, v in ds[i].items() if isinstance(v, torch.Tensor)}
            w = W // mcfg.stride
            for k in np.nonzero(t["mask"])[0]:
                iv, iu = divmod(int(t["index"][k]), w)
                uv = enc.decode_keypoint(np.array([iu, iv], float), t["offset"][k].astype(float), mcfg.stride)
                box = enc.decode_box2d(t["box2d"][k].astype(float), uv, mcfg.stride)
                assert box[0] >= -1e-3 and box[1] >= -1e-3, (i, box)
                assert box[2] <= W - 1 + 1e-3 and box[3] <= H - 1 + 1e-3, (i, box)
                cut += bool(box[0] < 1e-3 or box[2] > W - 1 - 1e-3)
    assert cut >= 3  # the crop did cut boxes


def test_rectify_augment_adds_the_border_and_keeps_geometry_and_labels(kitti_object_root):
    # The tilt-and-rectify round trip leaves the scene where it was (the labels stay valid) and changes
    # only the rectification's border, filled as the pipeline fills it; it is seeded, and off by default.
    mcfg = ModelConfig()
    ds = KittiDetectionDataset(
        kitti_object_root, mcfg, InputConfig(rectify_prob=1.0, rectify_sigma_deg=2.0), train=True
    )
    off = KittiDetectionDataset(kitti_object_root, mcfg, InputConfig(), train=True)
    image, intr, _, _ = ds.load(0)
    out = ds.rectify_augment(0, image, intr)
    assert np.array_equal(out, ds.rectify_augment(0, image, intr))
    assert off.rectify_draw(0) is None and off.rectify_augment(0, image, intr) is image
    R = ds.rectify_draw(0)
    ones = np.full(image.shape[:2], 255, np.uint8)
    back = rectify_image(perturb_image(ones, intr.K, R, interpolation=cv2.INTER_NEAREST).image, intr.K, R)
    border = back.image == 0
    assert 0.005 < border.mean() < 0.3
    assert not np.all(out[border] == 0, axis=1).any()  # filled, not black
    kernel = np.ones((5, 5), np.uint8)
    inner = cv2.erode((~border).astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    diff = np.abs(out.astype(float) - image.astype(float))[inner]
    shifted = np.abs(np.roll(image, 1, axis=0).astype(float) - image.astype(float))[inner]
    assert diff.mean() < 0.5 * shifted.mean()  # resampled twice, not moved by a pixel
    sample, plain = ds[0], off[0]
    for key in ("mask", "index", "depth", "dims", "offset"):
        assert torch.equal(sample[key], plain[key]), key
    assert not torch.equal(sample["image"], plain["image"])


def test_a_frame_without_its_label_file_is_left_out_not_taught_as_background(kitti_object_root, tmp_path, capsys):
    import shutil

    from conftest import copy_kitti_frames

    root = copy_kitti_frames(kitti_object_root, tmp_path / "root", ["000001", "000002"], ("image_2", "calib"))
    copy_kitti_frames(kitti_object_root, root, ["000001"], ("label_2",))
    (root / "label_2" / "000002.txt").write_text("")  # an empty file is a frame of no objects: kept
    ds = KittiDetectionDataset(root, ModelConfig(), InputConfig())
    assert [s for s, _ in ds.frames] == ["000001", "000002"]
    (root / "label_2" / "000002.txt").unlink()  # QA (session 23): a missing one was read as no objects
    ds = KittiDetectionDataset(root, ModelConfig(), InputConfig())
    assert [s for s, _ in ds.frames] == ["000001"]
    assert "no label file for 1 frame(s), left out: 000002" in capsys.readouterr().err
    # a frame without a calib file: left out with a word (it was silent), and an error when listed by name
    shutil.copy(kitti_object_root / "label_2" / "000001.txt", root / "label_2" / "000002.txt")
    (root / "calib" / "000002.txt").unlink()
    ds = KittiDetectionDataset(root, ModelConfig(), InputConfig())
    assert [s for s, _ in ds.frames] == ["000001"]
    assert "no calib file for 1 frame(s), left out: 000002" in capsys.readouterr().err
    (tmp_path / "list.txt").write_text("000001\n000002\n")
    with pytest.raises(InputError, match="frame 000002 listed but has no calib file"):
        KittiDetectionDataset(root, ModelConfig(), InputConfig(), tmp_path / "list.txt")


@pytest.mark.parametrize("flip", [False, True])
def test_a_box_maps_to_the_network_and_back(flip):
    # QA (session 30): box_from_net dividing the rows by sx (0.6 % off at 1242x375 -> 640x192) passed every test
    from detector.dataset import InputTransform

    tr = InputTransform(0.515, 0.512, 13, -4, 448, 192, flip)
    boxes = np.array([[100.0, 50.0, 300.0, 180.0], [700.0, 10.0, 820.0, 370.0]])
    net = tr.box_to_net(boxes)
    expect_u = boxes[:, [0, 2]] * 0.515 - 13
    if flip:
        expect_u = 448 - 1 - expect_u[:, ::-1]
    np.testing.assert_allclose(net[:, [0, 2]], expect_u, atol=1e-12)
    np.testing.assert_allclose(net[:, [1, 3]], boxes[:, [1, 3]] * 0.512 + 4, atol=1e-12)
    np.testing.assert_allclose(tr.box_from_net(net), boxes, atol=1e-9)


def test_the_tallest_image_the_detector_takes_is_four_widths():
    # check_input_size: an input up to MAX_INPUT_ASPECT (4) times as tall as wide is taken, one row of cells more
    # is not (160x640 px -> a 640x2560 input, exactly 4; 160x660 -> 640x2656)
    from detector.dataset import MAX_INPUT_ASPECT, check_input_size

    assert MAX_INPUT_ASPECT == 4
    tf = check_input_size(160, 640, InputConfig())
    assert (tf.width, tf.height) == (640, 2560)
    with pytest.raises(InputError, match="more than 4 times as tall as wide"):
        check_input_size(160, 660, InputConfig())


def test_a_frame_listed_twice_is_taken_once_and_said(tmp_path, capsys):
    # QA (session 35): `train --train-list` with a repeated stem trained that frame twice an epoch without a word
    from detector.dataset import read_split

    listed = tmp_path / "list.txt"
    listed.write_text("000000\n000000\n\n000001\n000000\n")
    assert read_split(tmp_path, listed) == ["000000", "000001"]
    err = capsys.readouterr().err
    assert "1 frame(s) listed more than once (e.g. 000000): each is taken once" in err
    listed.write_text("000001\n000000\n")
    assert read_split(tmp_path, listed) == ["000001", "000000"] and capsys.readouterr().err == ""
