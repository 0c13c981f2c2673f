"""``geomono intrinsics IMAGES... --pattern 9x6 --out FILE``: chessboard calibration with OpenCV.

FILE is a KITTI-style calib (``P0``..``P3`` = ``[K | 0]``) that every ``--calib`` accepts, plus a
``D:`` line of OpenCV distortion coefficients (k1 k2 p1 p2 k3) and ``image_size:`` (width height, px).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geomono.cli.common import check_out_file, same_file
from geomono.errors import InputError

#: Fewest inner corners along each side of the board (``cv2.findChessboardCorners`` needs more than 2).
MIN_PATTERN_CORNERS = 3
#: The most inner corners a board side may have: more is no printed board (99999x99999 asked numpy for 112 GiB).
MAX_PATTERN_CORNERS = 100

#: Fewer views of the board than this get a warning: one plane fixes only two constraints on ``K`` per view
#: (Zhang, PAMI 2000), so a single view leaves the focal length and the principal point to the fit's defaults.
MIN_GOOD_BOARDS = 3
#: The board's tilt to the image plane, deg, that at least one view needs: with less the focal length is free
MIN_BOARD_TILT_DEG = 5.0


@dataclass(frozen=True)
class ChessboardCalibration:
    """Result of a chessboard calibration.

    Attributes
    ----------
    K : (3, 3) float64, px.
    dist : (5,) float64, OpenCV coefficients k1 k2 p1 p2 k3.
    rms_px : float, RMS reprojection error, px.
    image_size : (width, height), px.
    found : list of Path, images where the board was found.
    missed : list of Path, images where it was not (or that are too small, or of another size).
    """

    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    found: list[Path]
    missed: list[Path]


def parse_pattern(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6) inner corners (columns, rows)."""
    try:
        cols, rows = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--pattern must look like 9x6 (inner corners), got {text!r}") from None
    if cols < MIN_PATTERN_CORNERS or rows < MIN_PATTERN_CORNERS:
        raise InputError(
            f"--pattern needs at least {MIN_PATTERN_CORNERS}x{MIN_PATTERN_CORNERS} inner corners, got {text!r}"
        )
    if cols > MAX_PATTERN_CORNERS or rows > MAX_PATTERN_CORNERS:
        raise InputError(
            f"--pattern has at most {MAX_PATTERN_CORNERS}x{MAX_PATTERN_CORNERS} inner corners (a printed board's), "
            f"got {text!r}"
        )
    return cols, rows


def calibrate_chessboard(paths: list[Path], pattern: tuple[int, int], square: float = 1.0) -> ChessboardCalibration:
    """Find the board in each image and fit ``K`` and distortion (``cv2.calibrateCamera``).

    Raises
    ------
    ImageReadError
        An image that is missing or cannot be decoded (the first one).
    InputError
        When no board is found, or the views do not constrain the camera. Images of another size than the most
        common one are skipped (up to 4 px larger: cropped). Fewer than :data:`MIN_GOOD_BOARDS` boards found is
        a warning on stderr.
    """
    import cv2

    from geomono.images import read_image, to_gray

    cols, rows = pattern
    obj = np.zeros((rows * cols, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    obj_points, img_points, found, missed = [], [], [], []
    # An unreadable image is the user's mistake (CONTRACTS.md). The reference size is the one most boards were
    # found at (the first board's made the result depend on the order: an odd-sized image first skipped the
    # 15 good boards).
    views = []
    for path in paths:
        gray = to_gray(read_image(path))
        views.append((path, gray, _find_board(gray, (cols, rows))))
    sizes = [(g.shape[1], g.shape[0]) for _, g, c in views if c is not None]
    size = max(sizes, key=lambda s: (sizes.count(s), -sizes.index(s))) if sizes else None
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
    for path, gray, corners in views:
        h, w = gray.shape
        if corners is not None and (w, h) != size:
            if w >= size[0] and h >= size[1] and w - size[0] <= 4 and h - size[1] <= 4:
                # a few pixels more at the right/bottom (1281x721 in the Udacity set): cropping there
                # keeps the top-left origin, so K is unchanged
                gray = gray[: size[1], : size[0]]
                corners = _find_board(gray, (cols, rows))
            else:
                print(
                    f"geomono intrinsics: skipping {path.name}: size {w}x{h} differs from {size[0]}x{size[1]}",
                    file=sys.stderr,
                )
                corners = None
        if corners is None:
            missed.append(path)
            continue
        corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), criteria)
        obj_points.append(obj)
        img_points.append(corners)
        found.append(path)
    if not found:
        raise InputError(f"no {cols}x{rows} chessboard found in any of the {len(paths)} images")
    if len(found) < MIN_GOOD_BOARDS:
        print(
            f"geomono intrinsics: warning: a chessboard in only {len(found)} image(s): the focal length and the "
            f"principal point are poorly constrained by fewer than {MIN_GOOD_BOARDS} views of it",
            file=sys.stderr,
        )
    try:
        rms, K, dist, rvecs, _ = cv2.calibrateCamera(obj_points, img_points, size, None, None)
    except cv2.error:  # e.g. every view square to the board (a scan, a rendering): a traceback from inside
        raise InputError(
            f"the calibration failed on the {len(found)} board view(s): they do not constrain the camera (all "
            "fronto-parallel?); add views with the board tilted by 20-40 degrees"
        ) from None
    if not (np.isfinite(K).all() and np.isfinite(dist).all() and math.isfinite(rms)):
        raise InputError(f"the calibration of the {len(found)} board view(s) did not converge (non-finite values)")
    # Zhang's method needs boards at angles to the image plane: views all square to the camera leave the focal
    # length free (three fronto-parallel views gave RMS 0.000 px and fx = 3.6e6 px, written as a valid camera)
    tilts = [math.degrees(math.acos(min(1.0, abs(cv2.Rodrigues(r)[0][2, 2])))) for r in rvecs]
    if max(tilts) < MIN_BOARD_TILT_DEG:
        raise InputError(
            f"every board view is within {max(tilts):.1f} deg of square to the camera: the focal length is not "
            f"constrained (fx = {K[0, 0]:.4g} px); add views with the board tilted by 20-40 degrees"
        )
    # a principal point outside the image is no camera's (a 3x3 board in one view gave cy = 2030 px for a 720-px
    # image, p1 = -1.1: written with exit 0, and every image it undistorted then read "too few segments (0)")
    w, h = size
    if not (0.0 <= K[0, 2] <= w - 1 and 0.0 <= K[1, 2] <= h - 1):
        raise InputError(
            f"the calibration of the {len(found)} board view(s) puts the principal point at ({K[0, 2]:.0f}, "
            f"{K[1, 2]:.0f}) px, outside the {w}x{h} image: no camera's; add views of the board across the image, "
            "tilted by 20-40 degrees"
        )
    return ChessboardCalibration(
        K=np.asarray(K, np.float64),
        dist=np.asarray(dist, np.float64).ravel(),
        rms_px=float(rms),
        image_size=size,
        found=found,
        missed=missed,
    )


def _find_board(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """The board's inner corners, ``(N, 1, 2) float32`` px, or None where there is no board to find.

    An image too small or too narrow for OpenCV's adaptive threshold (a side under about 15 px) makes
    ``cv2.findChessboardCorners`` raise: such an image holds no usable board.
    """
    import cv2

    try:
        ok, corners = cv2.findChessboardCorners(gray, pattern, None)
    except cv2.error:
        return None
    return corners if ok else None


def write_intrinsics_file(path: Path, calib: ChessboardCalibration) -> None:
    """Write the calib file (``P0..P3``, ``R0_rect``, ``D``, ``image_size``)."""
    from geomono.camera import Intrinsics
    from geomono.kitti import calib_from_intrinsics, write_calib

    w, h = calib.image_size
    matrices = calib_from_intrinsics(Intrinsics.from_K(calib.K, w, h))
    matrices["D"] = calib.dist
    matrices["image_size"] = np.array([w, h], np.float64)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_calib(path, matrices)


def _expand(items: list[str]) -> list[Path]:
    from geomono.inputs import list_images

    paths: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            paths.extend(list_images(p))
        elif p.is_file():
            paths.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    seen: set[Path] = set()  # a file named and inside a folder given: one view, not two
    paths = [p for p in paths if not (p.resolve() in seen or seen.add(p.resolve()))]
    if not paths:
        raise InputError(f"no input images in {', '.join(items) or 'the inputs'}")
    return paths


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    pattern = parse_pattern(args.pattern)
    if args.square_m is not None and not (math.isfinite(args.square_m) and args.square_m > 0):
        raise InputError(f"--square-m must be a finite number > 0, got {args.square_m}")
    paths = _expand(args.images)
    out = check_out_file(args.out, "--out")  # before the calibration: a bad path failed after it with a bare errno
    if any(same_file(out, p) for p in paths):
        raise InputError(f"{out}: --out is one of the input images")
    # in units of squares: K and the distortion do not depend on the size, and a size far from 1 ill-conditioned
    # OpenCV's solve (QA, session 37: --square-m 1e-30 failed as "all fronto-parallel?", 1e38 overflowed a cast)
    calib = calibrate_chessboard(paths, pattern, 1.0)
    write_intrinsics_file(out, calib)
    K, d = calib.K, calib.dist
    print(f"boards found: {len(calib.found)} of {len(paths)} images")
    print(f"RMS reprojection error: {calib.rms_px:.3f} px")
    print(
        f"fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} cy={K[1, 2]:.2f} px, "
        f"image {calib.image_size[0]}x{calib.image_size[1]}"
    )
    print("distortion k1 k2 p1 p2 k3: " + " ".join(f"{v:.5f}" for v in d))
    print(f"wrote {out}")
    return 0


def add_parser(subparsers) -> None:
    """Register ``geomono intrinsics``."""
    p = subparsers.add_parser(
        "intrinsics",
        help="chessboard calibration to a calib file every --calib accepts",
        description=__doc__.replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("images", nargs="+", metavar="IMAGES", help="chessboard images or folders of them")
    p.add_argument("--pattern", default="9x6", help="inner corners, columns x rows, at least 3x3 (default 9x6)")
    p.add_argument(
        "--square-m",
        type=float,
        default=None,
        help="square size in metres; nothing written depends on it (K and the distortion are scale-free)",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="calib file to write")
    p.set_defaults(func=run)
