"""The seed paper's perturbation protocol on a KITTI object root (``geomono perturb``).

MonoEF (Zhou et al., CVPR 2021, Sec. 4.2) perturbs KITTI images by camera pitch and roll drawn from
N(0, 1 deg). Per image: ``pitch, roll ~ N(0, sigma)``, ``R_cam_level = Rz(roll) @ Rx(pitch)``; the
image is warped by ``H_cam_level = K @ R_cam_level @ inv(K)`` (exact for every depth: the
perturbation is a rotation about the optical centre of camera 2, the image's camera); labels move
with the same rotation about camera 2's centre, ``X' = R (X + t) - t`` with ``t = K^-1 P2[:, 3]``
(:func:`geomono.boxes.rotate_object`), ``rotation_y`` becomes the heading of the rotated
box and ``alpha`` turns with it (a label's own alpha is kept at sigma 0). The 2D box is the
bounding box of the original 2D box's corners mapped by ``H_cam_level`` (the object's pixels
move exactly by that map), clipped to the image; its truncation grows by the part of the moved
box that leaves the image; a label whose moved box leaves the image entirely is dropped from
``label_2``. ``label_level`` is the input labels, unchanged; calib files are copied. Images are written as PNG
in their own depth, grey or colour as read (a float image as 8-bit colour). Output
pixels with no source get ``border_value`` (an 8-bit grey, times 257 on a 16-bit image); their fraction is
reported per frame in ``perturb.csv`` and summarised in ``perturb.json``.

A frame without a calib file (e.g. frame 000015 of the shared KITTI sample) is skipped with a
message and listed in ``perturb.json``; a calib file without ``P2``, with a non-zero ``D:`` line (the warp is a
pinhole camera's) or with an ``image_size:`` line (its ``P2`` may be another size's), an unreadable image, a root
without ``label_2`` or one whose every frame would be skipped is an error.
"""

from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geomono.boxes import box_through_homography, rotate_object
from geomono.camera import Intrinsics
from geomono.cli.common import refuse_output_in_root, say
from geomono.conventions import DRAWN_TILT_LIMIT_DEG
from geomono.errors import CalibFormatError, CameraError, ImageReadError, InputError, whole_frame, write_file_atomic
from geomono.images import read_image_stored, to_bgr8, write_png
from geomono.inputs import list_images, refuse_two_images_of_a_frame
from geomono.kitti import (
    KittiObject,
    attitude_csv_row,
    calib_matrix,
    camera_offset_m,
    deg_text,
    distortion_from_calib,
    key_place,
    read_calib,
    read_labels,
    write_labels,
)
from geomono.rectify import perturb_image
from geomono.rotation import H_cam_level, R_cam_level_from_angles


@dataclass(frozen=True)
class PerturbedFrame:
    """One perturbed frame.

    Attributes
    ----------
    stem : frame name.
    pitch_rad, roll_rad : the drawn attitude.
    border_fraction : fraction of output pixels without a source pixel.
    n_labels_in, n_labels_out : labels read and labels written to ``label_2``.
    """

    stem: str
    pitch_rad: float
    roll_rad: float
    border_fraction: float
    n_labels_in: int
    n_labels_out: int


@dataclass(frozen=True)
class PerturbSummary:
    """What :func:`perturb_root` wrote: frames done and frames skipped with their reasons."""

    out_dir: Path
    frames: list = field(default_factory=list)
    skipped: list = field(default_factory=list)


def p2_from_calib(path: Path) -> np.ndarray:
    """The 3x4 ``P2`` of a KITTI calib file; a file without it is an error (the image is camera 2's).

    Read from ``P2`` (object calib) or else ``P_rect_02`` (raw ``calib_cam_to_cam.txt``).

    Returns
    -------
    (3, 4) float64
        ``P2 / P2[2, 2]`` (normalised so that ``P[2, 2] = 1``), px.
    """
    calib = read_calib(path)
    for key in ("P2", "P_rect_02"):
        if key in calib:
            P = calib_matrix(calib, path, key)
            if P[0, 0] <= 0 or P[1, 1] <= 0 or abs(P[2, 2]) < 1e-12:
                raise CalibFormatError(f"{key_place(calib, path, key)}: {key} is not a camera matrix")
            return P / P[2, 2]
    raise CalibFormatError(f"{path}: no P2 matrix (the images of image_2 need camera 2's calibration)")


def _plausible_camera(P2: np.ndarray, calib_path: Path, width: int | None = None, height: int | None = None) -> None:
    """CalibFormatError naming the file when P2's camera is no pinhole camera's (:class:`Intrinsics`' own checks).

    (QA, session 37: a principal point of 1e300 px ended in a warp traceback, and a focal length of 1e300 px wrote an
    all-grey image without its labels at exit 0.)
    """
    try:
        Intrinsics.from_P(P2, width, height)
    except CameraError as exc:
        raise CalibFormatError(f"{calib_path}: P2: {exc}") from None


def perturb_labels(
    labels: list[KittiObject], P2: np.ndarray, R_cam_level: np.ndarray, width: int, height: int
) -> list[KittiObject]:
    """Labels of the level image -> labels of the image warped by ``H_cam_level`` (see module doc).

    Parameters
    ----------
    labels : the level image's objects (cam frame of ``P2``, m).
    P2 : (3, 4) float64 camera matrix, normalised (``P2[2, 2] = 1``), px.
    R_cam_level : (3, 3) float64 rotation, level -> cam (the perturbation).
    width, height : the image's size, px.
    """
    K = P2[:, :3]
    t_m = camera_offset_m(P2)
    H = H_cam_level(K, R_cam_level)
    out = []
    for obj in labels:
        box, inside = box_through_homography(obj.bbox, H, width, height)
        if box is None:
            continue
        if obj.type == "DontCare":
            out.append(obj.with_(bbox=box))
            continue
        moved = rotate_object(obj, R_cam_level, t_m=t_m)  # 3D fields; the 2D box is set below
        trunc = 1.0 - (1.0 - float(np.clip(obj.truncated, 0.0, 1.0))) * min(1.0, inside)
        out.append(moved.with_(bbox=box, truncated=float(np.clip(trunc, 0.0, 1.0))))
    return out


def _warn_if_tilted(data: Path) -> None:
    """Warn when ``data`` has an ``attitude.csv`` with a tilt: its images are no level camera's.

    perturb takes ``label_2`` as the level labels and writes only its own draw: on a ``synth`` root made with a
    tilt the written angles were 0.77 deg off the images' attitude on average.
    """
    csv = data / "attitude.csv"
    if not csv.is_file():
        return
    from geomono.errors import GeomonoError
    from geomono.kitti import read_attitude_csv

    try:
        tilts = read_attitude_csv(csv)
    except GeomonoError:  # not perturb's input to check: it reads no angles from it
        return
    tilted = [(f, p, r) for f, (p, r) in tilts.items() if abs(p) > 1e-9 or abs(r) > 1e-9]
    if tilted:
        f, p, r = tilted[0]
        say(
            f"geomono perturb: warning: {csv}: {len(tilted)} of its frames are already tilted (frame {f}: pitch "
            f"{math.degrees(p):.2f}, roll {math.degrees(r):.2f} deg): perturb takes label_2 as level and writes "
            "only its own draw, so the output's attitude.csv is not its images' attitude (perturb a level root: "
            "geomono synth --sigma-deg 0)"
        )


def _frames(root: Path) -> list[Path]:
    return list_images(root / "image_2")


def check_root(root: Path) -> None:
    """Raise InputError unless ``root`` is a KITTI object root with ``image_2`` and ``label_2``."""
    if not root.is_dir():
        raise InputError(f"{root}: not a folder")
    for sub in ("image_2", "label_2"):
        if not (root / sub).is_dir():
            raise InputError(f"{root}: no {sub}/ folder (a KITTI object root with image_2/, label_2/ and calib/)")


def perturb_root(
    data: str | Path,
    out_dir: str | Path,
    sigma_rad: float,
    seed: int,
    border_value: int = 0,
    progress: bool = False,
    overwrite: bool = False,
) -> PerturbSummary:
    """Apply the perturbation protocol to every frame of a KITTI object root (see module doc).

    Angles are drawn in sorted frame order from ``np.random.default_rng(seed)``, two per frame
    (pitch then roll), also for skipped frames, so a frame's angles depend only on its rank in the sorted
    ``image_2`` listing (not on which frames are skipped).
    An output folder that already holds frames is refused unless ``overwrite``.
    """
    data, out_dir = Path(data), Path(out_dir)
    if not (math.isfinite(sigma_rad) and sigma_rad >= 0):
        raise InputError(f"--sigma-deg must be >= 0, got {math.degrees(sigma_rad)}")
    check_root(data)
    refuse_output_in_root(out_dir, "--out", data)  # the root itself too
    frames = _frames(data)
    if not frames:
        raise InputError(f"{data / 'image_2'}: no images")
    refuse_two_images_of_a_frame(data / "image_2", frames)
    _warn_if_tilted(data)
    usable = 0
    for img_path in frames:  # a bad calib or label line fails here, before the output folder is made
        calib_path, label_path = data / "calib" / f"{img_path.stem}.txt", data / "label_2" / f"{img_path.stem}.txt"
        if calib_path.is_file() and label_path.is_file():
            usable += 1
            _plausible_camera(p2_from_calib(calib_path), calib_path)
            calib = read_calib(calib_path)
            if calib.get("image_size") is not None:
                # P2 is the camera of that size (geomono intrinsics writes the line); the image may be another
                # size, and the warp took the unscaled K (83 grey levels off at half size) while every other
                # command reads the copied calib scaled: attitude.csv was not the rotation applied
                raise InputError(
                    f"{calib_path}: an image_size line (a camera calibrated at one size): perturb needs the images' "
                    "own P2; write the calib for the images' size without it"
                )
            if distortion_from_calib(calib_path, calib) is not None:
                # K R K^-1 rotates a pinhole image; a distorted one came out neither rotated nor with its D: line
                raise InputError(
                    f"{calib_path}: a D: line (lens distortion): perturb rotates pinhole images; undistort the frames "
                    "first (geomono run and detect undistort by it) and write their calib without it"
                )
            read_labels(label_path)
    if not usable:  # every frame would be skipped: said before any output (one left files a rerun refused)
        raise InputError(
            f"{data}: no frame has both a calib and a label file ({len(frames)} image(s)): nothing to perturb"
        )
    from geomono.synth import frame_files, prepare_output

    prepare_output(out_dir, overwrite)
    rng = np.random.default_rng(int(seed))
    done: list[PerturbedFrame] = []
    skipped: list[dict] = []
    iterator = frames
    if progress:
        from tqdm import tqdm

        iterator = tqdm(frames, desc="perturb", unit="frame")
    limit = math.radians(DRAWN_TILT_LIMIT_DEG)  # the draws are clipped there (attitude.csv refuses 90 deg)
    with open(out_dir / "attitude.csv", "w") as att, open(out_dir / "perturb.csv", "w") as rep:
        att.write("frame,pitch_deg,roll_deg\n")
        rep.write("frame,pitch_deg,roll_deg,border_fraction,labels_in,labels_out\n")
        for img_path in iterator:
            stem = img_path.stem
            pitch, roll = (float(v) for v in np.clip(rng.normal(0.0, 1.0, 2) * sigma_rad, -limit, limit))
            calib_path = data / "calib" / f"{stem}.txt"
            label_path = data / "label_2" / f"{stem}.txt"
            reason = None
            if not calib_path.is_file():
                reason = "no calib file"
            elif not label_path.is_file():
                reason = "no label file"
            if reason:
                say(f"geomono perturb: skipping {stem}: {reason}")
                skipped.append({"frame": stem, "reason": reason})
                continue
            P2 = p2_from_calib(calib_path)
            try:  # (decoded here, not in the check above: every image read twice would cost a KITTI run minutes)
                image = read_image_stored(img_path)  # written back in its own depth: grey stays grey, 16-bit 16-bit
            except ImageReadError as exc:
                raise ImageReadError(
                    f"{exc}; {out_dir} holds the {len(done)} frame(s) before it and no perturb.json (incomplete): "
                    "mend or remove the image, then run again with --overwrite"
                ) from None
            if image.dtype not in (np.uint8, np.uint16):  # what a PNG can hold
                image = to_bgr8(image)
            h, w = image.shape[:2]
            try:  # against the image's size, now known
                _plausible_camera(P2, calib_path, w, h)
            except CalibFormatError as exc:
                raise CalibFormatError(
                    f"{exc}; {out_dir} holds the {len(done)} frame(s) before it and no perturb.json (incomplete): "
                    "mend the calib, then run again with --overwrite"
                ) from None
            R = R_cam_level_from_angles(pitch, roll)
            fill = border_value * (257 if image.dtype == np.uint16 else 1)  # the same grey on a 16-bit scale
            warped = perturb_image(image, P2[:, :3], R, border_value=(fill,) * 3)
            labels = read_labels(label_path)
            moved = perturb_labels(labels, P2, R, w, h)
            written = frame_files(out_dir, stem)
            out_img, out_calib, out_label_cam, out_label_level = written
            with whole_frame(written, (att, rep)):  # no image without its calib, labels or rows
                shutil.copyfile(calib_path, out_calib)
                shutil.copyfile(label_path, out_label_level)
                write_labels(out_label_cam, moved)
                write_png(out_img, warped.image, 3)  # (a kill mid-write left a cut PNG)
                att.write(attitude_csv_row(stem, pitch, roll))
                rep.write(
                    f"{stem},{deg_text(pitch)},{deg_text(roll)},{warped.border_fraction:.6f},{len(labels)},"
                    f"{len(moved)}\n"
                )
                att.flush()
                rep.flush()
            done.append(PerturbedFrame(stem, pitch, roll, warped.border_fraction, len(labels), len(moved)))
    fractions = [f.border_fraction for f in done]
    report = {
        "data": str(data),
        "sigma_deg": round(math.degrees(sigma_rad), 12),  # the flag's degrees back (3 read 3.0000000000000004)
        "seed": int(seed),
        "frames": len(done),
        "skipped": skipped,
        "border_fraction_mean": float(np.mean(fractions)) if fractions else None,
        "border_fraction_max": float(np.max(fractions)) if fractions else None,
    }
    write_file_atomic(out_dir / "perturb.json", json.dumps(report, indent=2) + "\n")
    return PerturbSummary(out_dir, done, skipped)
