import cv2
import numpy as np
import pytest

from geomono.rectify import perturb_image, rectify_image
from geomono.rotation import R_cam_level_from_angles
from geomono.video import VideoWriter

K = np.array([[700.0, 0, 320.0], [0, 700.0, 120.0], [0, 0, 1.0]])


def test_perturb_then_rectify_gives_back_the_image_inside_the_border():
    rng = np.random.default_rng(0)
    img = cv2_blur(rng.integers(0, 255, (240, 640, 3), dtype=np.uint8))
    R = R_cam_level_from_angles(np.radians(1.0), np.radians(-1.5))
    pert = perturb_image(img, K, R)
    assert 0.0 < pert.border_fraction < 0.2
    back = rectify_image(pert.image, K, R)
    inner = np.s_[30:-30, 30:-30]
    err = np.abs(back.image[inner].astype(int) - img[inner].astype(int))
    assert np.median(err) <= 2 and np.mean(err) < 4
    assert rectify_image(img, K, np.eye(3)).border_fraction == 0.0


def test_replicate_border_fills_with_the_source_edge():
    # A tilted frame rectified for the detector: no black pixels, the same border fraction reported, and
    # each filled pixel takes the colour of the source's nearest edge.
    img = np.zeros((240, 640, 3), np.uint8)
    img[:, :] = (10, 200, 60)
    img[:120] = (200, 30, 90)  # top half another colour
    R = R_cam_level_from_angles(0.0, np.radians(3.0))  # rolled: two opposite corners have no source
    black = rectify_image(img, K, R)
    filled = rectify_image(img, K, R, border="replicate")
    assert black.border_fraction == filled.border_fraction > 0.01
    no_source = np.all(black.image == 0, axis=2)
    assert no_source.any() and not np.all(filled.image == 0, axis=2).any()
    inside = (
        cv2.erode(
            (~no_source).astype(np.uint8), np.ones((5, 5), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0
        )
        > 0
    )  # off the blended edge
    assert np.abs(filled.image[inside].astype(int) - black.image[inside]).max() <= 1
    # Rows near the top that have no source take the top half's colour, near the bottom the bottom half's.
    top, bottom = filled.image[:5][no_source[:5]], filled.image[-5:][no_source[-5:]]
    assert len(top) and np.all(np.abs(top.astype(int) - (200, 30, 90)) <= 1)
    assert len(bottom) and np.all(np.abs(bottom.astype(int) - (10, 200, 60)) <= 1)
    with pytest.raises(ValueError, match="border"):
        rectify_image(img, K, R, border="mirror")


def cv2_blur(img):
    import cv2

    return cv2.GaussianBlur(img, (0, 0), 3)


def test_video_writer_round_trip(tmp_path):
    import av

    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=10) as w:
        for i in range(5):
            w.write(np.full((51, 75, 3), i * 40, np.uint8))
    with av.open(str(path)) as c:
        frames = [f.to_ndarray(format="bgr24") for f in c.decode(video=0)]
    assert len(frames) == 5 and frames[0].shape == (52, 76, 3)
    assert abs(int(frames[4][10, 10, 0]) - 160) < 6


@pytest.mark.parametrize("shift", [(10, 5), (-7, 0), (0, -12)])
def test_border_fraction_is_the_share_of_pixels_without_a_source(shift):
    # A whole-pixel shift leaves an exact strip without a source: its area over the image's (the learned
    # estimator's border gate and perturb.json report this number; it could be 1.5x too large unnoticed)
    from geomono.rectify import warp

    w, h = 100, 80
    tx, ty = shift
    H = np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])
    out = warp(np.full((h, w, 3), 200, np.uint8), H)
    assert out.border_fraction == pytest.approx(1.0 - (w - abs(tx)) * (h - abs(ty)) / (w * h), abs=1e-12)
    assert out.border_fraction == pytest.approx(float(np.mean(out.image[..., 0] == 0)), abs=1e-12)


def test_warp_refuses_what_it_cannot_warp_and_keeps_a_single_channel():
    # QA (session 30): int32 and bool images raised OpenCV's remap assertion; a NaN homography gave an all-border
    # image (border fraction 1.0) without a word; an (H, W, 1) image came back (H, W)
    from geomono.rectify import warp

    one = warp(np.arange(120, dtype=np.uint8).reshape(10, 12, 1), np.eye(3))
    assert one.image.shape == (10, 12, 1) and (one.image[:, :, 0] == np.arange(120).reshape(10, 12)).all()
    for dtype in (np.int32, bool):
        with pytest.raises(ValueError, match="uint8, uint16, int16, float32 or float64"):
            warp(np.zeros((10, 12), dtype), np.eye(3))
    for H in (np.full((3, 3), np.nan), np.zeros((3, 3)), np.eye(2)):
        with pytest.raises(ValueError, match="finite, invertible 3x3 homography"):
            warp(np.zeros((10, 12), np.uint8), H)
    assert warp(np.zeros((10, 12), np.float32), np.eye(3), size=(5.0, 4.0)).image.shape == (4, 5)


@pytest.mark.parametrize("border", ["constant", "replicate"])
def test_pixels_whose_source_lies_behind_the_camera_are_border(border):
    # QA (session 36): a wide lens turned far enough sees rays from behind the first camera; OpenCV divided by
    # their negative depth and filled 41 000 of them with a mirrored copy of the image, and border_fraction
    # left them out (0.39 reported where 0.53 had no source)
    from geomono.camera import Intrinsics
    from geomono.rotation import H_level_cam

    intr = Intrinsics.from_fov(140, 640, 480)
    R = R_cam_level_from_angles(np.radians(60), 0.0)
    out = rectify_image(np.full((480, 640, 3), 200, np.uint8), intr.K, R, border=border, border_value=(1, 2, 3))
    uu, vv = np.meshgrid(np.arange(640.0), np.arange(480.0))
    depth = (np.linalg.inv(H_level_cam(intr.K, R)) @ np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]))[2]
    behind = depth.reshape(480, 640) <= 0
    assert 0.3 < behind.mean() < 0.4
    assert (out.image[behind] == (1, 2, 3)).all()
    assert out.border_fraction >= behind.mean()
    if border == "constant":
        assert out.border_fraction == pytest.approx(
            float(np.mean(out.image[..., 0] == 1)), abs=1e-3
        )  # interpolated edge
    # the border value as OpenCV writes it, rounded and saturated (astype wrapped 300 to 44; a review)
    odd = rectify_image(np.full((480, 640, 3), 200, np.uint8), intr.K, R, border_value=(300, -5, 2.6))
    assert (odd.image[behind] == (255, 0, 3)).all() and (odd.image[0, 0] == (255, 0, 3)).all()
    # a camera that sees nothing behind the other is untouched by the rule: the same pixels as before
    small = R_cam_level_from_angles(np.radians(5), np.radians(-3))
    img = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    K = Intrinsics.from_fov(60, 160, 120).K
    expected = cv2.warpPerspective(img, H_level_cam(K, small), (160, 120), flags=cv2.INTER_LINEAR)
    assert (rectify_image(img, K, small).image == expected).all()
