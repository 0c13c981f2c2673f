import numpy as np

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
