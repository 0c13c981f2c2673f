import cv2
import numpy as np
import pytest

from geomono.camera import Intrinsics
from geomono.errors import ImageReadError, InputError
from geomono.images import read_image, resize
from geomono.inputs import expand_inputs


def test_read_image_variants(tmp_path):
    grey = (np.arange(64 * 48) % 256).astype(np.uint8).reshape(48, 64)
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    cv2.imwrite(str(tmp_path / "d16.png"), grey.astype(np.uint16) * 257)
    cv2.imwrite(str(tmp_path / "rgba.png"), np.dstack([grey, grey, grey, grey]))
    for name in ("g.png", "d16.png", "rgba.png"):
        img = read_image(tmp_path / name)
        assert img.shape == (48, 64, 3) and img.dtype == np.uint8
        np.testing.assert_array_equal(img[:, :, 0], grey)
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(ImageReadError, match="cannot decode"):
        read_image(tmp_path / "junk.png")
    with pytest.raises(ImageReadError, match="not found"):
        read_image(tmp_path / "missing.png")


def test_resize_keeps_K_consistent():
    img = np.zeros((100, 200, 3), np.uint8)
    img[40, 120] = 255
    intr = Intrinsics(100.0, 100.0, 99.5, 49.5, 200, 100)
    small, small_intr = resize(img, intr, 0.5)
    assert small.shape[:2] == (50, 100) and small_intr.size == (100, 50)
    v, u = np.unravel_index(np.argmax(small[:, :, 0]), small.shape[:2])
    assert abs(u - 60) <= 1 and abs(v - 20) <= 1


def test_expand_inputs(tmp_path, kitti_object_root):
    frames = expand_inputs([kitti_object_root])
    assert [f.frame for f in frames][:3] == ["000000", "000001", "000002"]
    assert frames[0].calib_path is not None and frames[-1].frame == "000015" and frames[-1].calib_path is None
    with pytest.raises(InputError):
        expand_inputs([tmp_path / "nope"])
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(InputError, match="not an image"):
        expand_inputs([tmp_path / "a.txt"])
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images"):
        expand_inputs([empty])


def test_a_kitti_odometry_sequence_folder_gives_its_images_with_its_calib_txt(tmp_path):
    # QA (session 35): attitude and detect took image_2/ without the sequence's calib.txt (a 70-degree view assumed,
    # where run and calibrate read it) and called an image_0/-only sequence a folder without images
    for sub in ("image_2", "image_0"):
        seq = tmp_path / sub / "06"
        (seq / sub).mkdir(parents=True)
        cv2.imwrite(str(seq / sub / "000000.png"), np.zeros((8, 8), np.uint8))
        (seq / "times.txt").write_text("0.0\n")
        assert [(f.image_path, f.calib_path) for f in expand_inputs([seq])] == [(seq / sub / "000000.png", None)]
        (seq / "calib.txt").write_text("P0: 1 0 4 0 0 1 4 0 0 0 1 0\n")
        assert [(f.image_path, f.calib_path) for f in expand_inputs([seq])] == [
            (seq / sub / "000000.png", seq / "calib.txt")
        ]
    (seq / "image_2").mkdir()  # both: the colour camera's, as run takes, even empty (run refuses that too)
    with pytest.raises(InputError, match="no images"):
        expand_inputs([seq])
    cv2.imwrite(str(seq / "image_2" / "000000.png"), np.zeros((8, 8), np.uint8))
    assert [f.image_path for f in expand_inputs([seq])] == [seq / "image_2" / "000000.png"]


def test_a_broken_link_in_a_folder_is_a_frame_that_fails_to_read_naming_its_target(tmp_path):
    # session 35: list_images kept only is_file() entries, so a dangling link was left out of every command's
    # frames silently (exit 0, a frame missing from the outputs)
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 8), np.uint8))
    (tmp_path / "b.png").symlink_to(tmp_path / "gone" / "b.png")
    (tmp_path / "c.png").mkdir()  # a folder with an image's name is still no image
    (tmp_path / "d.txt").symlink_to(tmp_path / "gone" / "d.txt")  # nor a link with another suffix
    assert [f.image_path.name for f in expand_inputs([tmp_path])] == ["a.png", "b.png"]
    with pytest.raises(ImageReadError, match=r"b.png: image not found \(a broken link to .*gone/b.png\)"):
        read_image(tmp_path / "b.png")


def test_png_params_write_a_lossless_png_with_the_up_filter(tmp_path):
    from geomono.images import png_params

    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    for level in (0, 1, 3):
        params = png_params(level)
        assert params[:2] == [cv2.IMWRITE_PNG_COMPRESSION, level]
        if hasattr(cv2, "IMWRITE_PNG_FILTER"):
            assert params[2:] == [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
        path = tmp_path / f"{level}.png"
        assert cv2.imwrite(str(path), image, params)
        assert np.array_equal(cv2.imread(str(path), cv2.IMREAD_UNCHANGED), image)


def _with_exif_orientation(jpeg: bytes, orientation: int) -> bytes:
    """A JPEG with an APP1 EXIF segment whose one tag is Orientation (0x0112), right after the SOI marker."""
    import struct

    ifd = struct.pack("<H", 1) + struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack("<I", 0)
    payload = b"Exif\x00\x00" + b"II*\x00" + struct.pack("<I", 8) + ifd
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + jpeg[2:]


def test_an_exif_orientation_is_applied_and_a_non_finite_pixel_does_not_decide_the_range(tmp_path):
    # QA (session 25): IMREAD_UNCHANGED ignored the EXIF orientation (a phone JPEG tagged "rotate 90" read as
    # 375x1242, valid, its pitch 1.3 deg off); one +inf pixel read a 0..1 float image as 0..255, all black
    from geomono.images import to_bgr8
    from geomono.segments import gray8

    upright = np.zeros((40, 120, 3), np.uint8)
    upright[:, :60] = 200  # bright left half
    stored = cv2.rotate(upright, cv2.ROTATE_90_COUNTERCLOCKWISE)  # what a camera held sideways stores
    ok, jpeg = cv2.imencode(".jpg", stored, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok
    (tmp_path / "tagged.jpg").write_bytes(_with_exif_orientation(jpeg.tobytes(), 6))  # 6: rotate 90 clockwise
    image = read_image(tmp_path / "tagged.jpg")
    assert image.shape == (40, 120, 3)
    assert image[:, :50].mean() > 150 and image[:, 70:].mean() < 50
    f = np.full((20, 30), 0.5, np.float32)
    f[0, 0] = np.inf
    f[1, 1] = np.nan
    for out in (to_bgr8(f)[..., 0], gray8(f)):
        # 0.5 of 255, truncated; the NaN pixel filled from its surroundings (it read 0: session 35, below)
        assert out[5, 5] == 127 and out[0, 0] == 127 and abs(int(out[1, 1]) - 127) <= 3


def test_a_float_images_nan_pixels_are_filled_not_black_and_make_no_edges(kitti_object_root):
    # QA (session 35): NaN read as black; 1 % of them scattered over a KITTI frame made edges of their own and moved
    # the estimate (roll 18.5 deg where the clean frame reads -2.3, valid) through the API and the command line
    import math

    from geomono.attitude import estimate_attitude
    from geomono.images import to_bgr8
    from geomono.kitti import intrinsics_from_calib
    from geomono.segments import gray8

    image = read_image(kitti_object_root / "image_2" / "000001.png")
    f = image.astype(np.float64) / 255.0
    holes = np.random.default_rng(1).random(image.shape[:2]) < 0.01
    with_nan = np.where(holes[:, :, None], np.nan, f)
    filled = to_bgr8(with_nan)
    assert np.abs(filled[holes].astype(int) - image[holes].astype(int)).mean() < 12  # black would be ~90 off
    np.testing.assert_array_equal(filled[~holes], image[~holes])
    np.testing.assert_array_equal(gray8(with_nan), cv2.cvtColor(filled, cv2.COLOR_BGR2GRAY))
    intr = intrinsics_from_calib(kitti_object_root / "calib" / "000001.txt", image.shape[1], image.shape[0])
    clean, holed = estimate_attitude(image, intr), estimate_attitude(with_nan, intr)
    for angle in ("pitch", "roll"):
        d = math.degrees(getattr(holed, f"{angle}_rad") - getattr(clean, f"{angle}_rad"))
        assert abs(d) < 0.1, (angle, d)
    # a large NaN area stays black, as a warp's border is (inpainted, its streaks read as segments: a NaN border of
    # a tilted frame read roll 22.7 deg, valid, where the black one reads 2.97; a review of this change)
    from geomono.rectify import perturb_image
    from geomono.rotation import R_cam_level_from_angles

    warped = perturb_image(image, intr.K, R_cam_level_from_angles(math.radians(4.0), math.radians(5.0))).image
    border = np.all(warped == 0, axis=2)
    nan_border = np.where(border[:, :, None], np.nan, warped / 255.0)
    np.testing.assert_array_equal(to_bgr8(nan_border), warped)
    # a NaN in the alpha alone is dropped with it; other shapes are the usual error
    bgra = np.dstack([f, np.where(holes, np.nan, 1.0)])
    np.testing.assert_array_equal(to_bgr8(bgra), image)
    with pytest.raises(ImageReadError, match="unsupported image shape"):
        to_bgr8(np.full(5, np.nan))


def test_undistortion_maps_are_kept_per_camera_not_per_file():
    # QA (session 27): frames each with its own calib file of one lens built a map a frame
    from geomono.images import Undistortion

    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    d = np.array([-0.2, 0.05, 0, 0, 0])
    a = Undistortion.cached(K, d, 320, 240)
    assert Undistortion.cached(K.copy(), d.copy(), 320, 240) is a
    assert Undistortion.cached(K, d * 0.5, 320, 240) is not a and Undistortion.cached(K, d, 321, 240) is not a
    img = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    np.testing.assert_array_equal(a(img), Undistortion(K, d, 320, 240)(img))


def test_an_image_past_opencvs_pixel_limit_is_a_read_error(tmp_path):
    # QA (session 29): a 40000x30000 PNG header (2^30 pixels is OpenCV's limit) gave a cv2.error traceback
    import struct
    import zlib

    from geomono.errors import ImageReadError
    from geomono.images import read_image

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", 40000, 30000, 8, 0, 0, 0, 0)
    png = (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b"")
    )
    (tmp_path / "huge.png").write_bytes(png)
    with pytest.raises(ImageReadError, match="huge.png: cannot decode image"):
        read_image(tmp_path / "huge.png")


def test_to_gray_gives_8_bit_grey_of_any_image():
    # QA (session 30): a uint16 image came back uint16; float64 and (H, W, 1) images raised OpenCV's assertion
    from geomono.images import to_gray

    bgr = np.zeros((4, 5, 3), np.uint8)
    bgr[..., 1] = 200
    want = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    for image in (bgr, bgr.astype(np.uint16) * 257, bgr.astype(np.float64) / 255.0):
        out = to_gray(image)
        assert out.dtype == np.uint8 and out.shape == (4, 5)
        assert np.abs(out.astype(int) - want).max() <= 1
    assert (to_gray(want[:, :, None]) == want).all() and to_gray(want) is want


def _grey_alpha_png(grey: np.ndarray, alpha: np.ndarray) -> bytes:
    """A PNG of colour type 4 (grey with alpha), built from the PNG spec (OpenCV writes none)."""
    import struct
    import zlib

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    depth = 16 if grey.dtype == np.uint16 else 8
    h, w = grey.shape
    pixels = np.dstack([grey, alpha]).astype(">u2" if depth == 16 else np.uint8)
    rows = b"".join(b"\x00" + pixels[y].tobytes() for y in range(h))  # filter 0 on every row
    ihdr = struct.pack(">IIBBBBB", w, h, depth, 4, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_a_grey_png_with_alpha_is_read_as_stored_grey_without_its_alpha(tmp_path, dtype):
    # OpenCV decodes grey + alpha as three equal colour channels: perturb then wrote a grey frame as colour
    from geomono.images import read_image_stored

    rng = np.random.default_rng(0)
    top = 65535 if dtype == np.uint16 else 255
    grey = rng.integers(0, top + 1, (12, 20)).astype(dtype)
    alpha = rng.integers(0, top + 1, (12, 20)).astype(dtype)
    path = tmp_path / "ga.png"
    path.write_bytes(_grey_alpha_png(grey, alpha))
    stored = read_image_stored(path)
    assert stored.shape == (12, 20) and stored.dtype == dtype
    np.testing.assert_array_equal(stored, grey)
    assert read_image(path).shape == (12, 20, 3)  # the detector's reader still gives colour
    # a colour PNG is not taken for one (its colour type is 2), nor a colour JPEG whose 26th byte happens to be 4
    # (a quantisation table's value: quality 88 here; the mutation audit of session 31)
    colour = rng.integers(0, 256, (12, 20, 3)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "c.png"), colour)
    np.testing.assert_array_equal(read_image_stored(tmp_path / "c.png"), colour)
    ok, jpeg = cv2.imencode(".jpg", colour, [cv2.IMWRITE_JPEG_QUALITY, 88])
    assert ok and jpeg[25] == 4
    (tmp_path / "c.jpg").write_bytes(jpeg.tobytes())
    np.testing.assert_array_equal(read_image_stored(tmp_path / "c.jpg"), cv2.imdecode(jpeg, cv2.IMREAD_COLOR))
