"""KITTI object-format files: calibration and labels.

Calib files hold ``KEY: v1 v2 ...`` lines (``P0``..``P3``, ``R0_rect``, ``Tr_velo_to_cam``, odometry's
``Tr``, tracking's ``R_rect``); any subset is accepted, and :func:`intrinsics_from_calib` needs ``P2``
alone (else ``P0``). Labels: one object a line, 15 fields (16 with a score), frames ``cam`` (labels of
``label_2``) or ``level`` (``label_level``), metres and radians.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from geomono.camera import Intrinsics
from geomono.errors import CalibFormatError, CameraError, LabelFormatError, read_text, write_file_atomic

_KEY_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*[:=]?\s*(.*)$")


# ---------------------------------------------------------------------------------------------- calib
class CalibLines(dict):
    """:func:`read_calib`'s ``{key: float64 array}``, with ``lines``: the line each key was read from."""

    lines: dict[str, int]


def key_place(calib: dict, path: str | Path, key: str) -> str:
    """``path:line`` of ``key`` where ``calib`` came from :func:`read_calib`, else ``path``: an error's prefix."""
    line = getattr(calib, "lines", {}).get(key)
    return f"{path}:{line}" if line is not None else str(path)


def read_calib(path: str | Path) -> CalibLines:
    """Read a KITTI calib file into ``{key: float64 array}`` (flat, as written; ``.lines`` the keys' lines).

    Blank lines are skipped; a line that has a key but non-numeric values is an error naming the
    file and line. Accepts ``KEY: values``, ``KEY values`` (tracking calib) and ``KEY=values``.
    """
    path = Path(path)
    text = read_text(path, "calib file", CalibFormatError)
    out = CalibLines()
    seen: dict[str, int] = {}
    out.lines = seen
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = _KEY_RE.match(line)
        if not m:
            raise CalibFormatError(f"{path}:{lineno}: not a 'KEY: values' line: {line.strip()[:60]!r}")
        key, rest = m.group(1), m.group(2).replace(",", " ").split()
        if key == "calib_time":  # the date line of KITTI raw's calib_cam_to_cam.txt (P_rect_02 follows)
            continue
        try:
            values = np.array([float(x) for x in rest], dtype=np.float64)
        except ValueError:
            raise CalibFormatError(f"{path}:{lineno}: non-numeric value in {key!r}") from None
        if values.size and not np.all(np.isfinite(values)):
            raise CalibFormatError(f"{path}:{lineno}: NaN or infinity in {key!r}")
        if key in out:  # which of two P2 lines holds the camera? (the last one was kept without a word)
            raise CalibFormatError(f"{path}:{lineno}: {key!r} given a second time (first on line {seen[key]})")
        seen[key] = lineno
        out[key] = values
    return out


#: The keys of the camera matrix, in the order they are looked for: camera 2, else camera 0.
PROJECTION_KEYS = ("P2", "P_rect_02", "P0", "P_rect_00")


def projection_key(calib: dict) -> str | None:
    """The key :func:`projection_matrix` reads (:data:`PROJECTION_KEYS`' first present), None without one."""
    return next((key for key in PROJECTION_KEYS if key in calib), None)


def calib_matrix(calib: dict[str, np.ndarray], path: str | Path, key: str) -> np.ndarray:
    """``calib[key]`` as a 3x4 matrix; without 12 values a CalibFormatError naming its file and line."""
    values = calib[key]
    if values.size != 12:
        raise CalibFormatError(f"{key_place(calib, path, key)}: {key} has {values.size} values, expected 12")
    return values.reshape(3, 4)


def projection_matrix(calib: dict[str, np.ndarray], path: str | Path = "<calib>") -> np.ndarray:
    """The 3x4 matrix of camera 2 (``P2``), else camera 0 (``P0``), from :func:`read_calib`'s dict."""
    key = projection_key(calib)
    if key is None:
        raise CalibFormatError(f"{path}: no P2 or P0 matrix")
    return calib_matrix(calib, path, key)


def camera_offset_m(P: np.ndarray) -> np.ndarray:
    """Offset of a camera from the label frame, ``K^-1 P[:, 3]``, (3,) float64 metres.

    KITTI labels are in the rectified camera-0 frame; a label point ``X`` is at ``X + t`` in the frame
    whose projection is ``K`` alone (about (0.06, 0, 0) m for camera 2).
    """
    P = np.asarray(P, dtype=np.float64)
    return np.linalg.solve(P[:, :3], P[:, 3])


def calib_camera_offset_m(path: str | Path, camera: int | None = None) -> np.ndarray:
    """:func:`camera_offset_m` of the ``P2`` (else ``P0``) of a calib file; of ``P<camera>`` where it has one.

    ``camera``: the camera the frames are of (a KITTI odometry sequence's ``image_0/`` frames are camera 0's,
    whose ``P0`` has no offset; with ``P2``'s their boxes were 6 cm off), :func:`camera_of_image`.
    """
    calib = read_calib(path)
    key = f"P{camera}" if camera is not None and f"P{camera}" in calib else projection_key(calib)
    P = projection_matrix(calib, path) if key is None else calib_matrix(calib, path, key)
    try:
        Intrinsics.from_P(P)  # a P0 of zeros (only P2 had been checked, by the intrinsics) was LinAlgError
    except CameraError as exc:
        raise CalibFormatError(f"{key_place(calib, path, key)}: {exc}") from None
    return camera_offset_m(P)


def camera_of_image(image_path: str | Path) -> int | None:
    """The KITTI camera of an image by its folder (``.../image_0/000001.png`` -> 0), None in another folder."""
    name = Path(image_path).parent.name
    return int(name[6:]) if re.fullmatch(r"image_\d", name) else None


def intrinsics_from_calib(
    path: str | Path, width: int | None = None, height: int | None = None, calib: dict | None = None
) -> Intrinsics:
    """Intrinsics from a KITTI object calib, odometry ``calib.txt`` or a ``geomono intrinsics`` file.

    ``calib``: the file's matrices when the caller has already read them (:func:`read_calib`); ``path`` then
    names the file in messages only.
    """
    if calib is None:
        calib = read_calib(path)
    P = projection_matrix(calib, path)
    try:
        return Intrinsics.from_P(P, width, height)
    except CameraError as exc:
        raise CalibFormatError(f"{key_place(calib, path, projection_key(calib))}: {exc}") from None


def calib_image_size(path: str | Path, calib: dict | None = None) -> np.ndarray | None:
    """A calib file's ``image_size:`` (width, height), None without one; CalibFormatError unless two positive integers.

    ``calib``: the file's :func:`read_calib`, when read already. ``0 0`` divided by zero in the scaling (a
    traceback), and one value was ignored.
    """
    calib = read_calib(path) if calib is None else calib
    size = calib.get("image_size")
    if size is None:
        return None
    if size.size != 2 or not all(v >= 1 and v == int(v) for v in size):
        shown = " ".join(f"{v:g}" for v in size)
        raise CalibFormatError(
            f"{key_place(calib, path, 'image_size')}: image_size must be two positive integers (width height), "
            f"got {shown!r}"
        )
    return size


#: The largest |distortion coefficient| a calib's ``D:`` line may hold: real lenses, the rational model's
#: denominator terms included, stay far below it.
MAX_DISTORTION_COEFF = 1e4


def distortion_from_calib(path: str | Path, calib: dict | None = None) -> np.ndarray | None:
    """OpenCV distortion coefficients (``D:`` line written by ``geomono intrinsics``), or None (none, or all zero).

    ``calib``: the file's :func:`read_calib`, when read already. Raises CalibFormatError for a count OpenCV does
    not take (4, 5, 8, 12 or 14; :func:`read_calib` refuses NaN).
    """
    calib = read_calib(path) if calib is None else calib
    d = calib.get("D")
    if d is None or d.size == 0:
        return None
    if d.size not in (4, 5, 8, 12, 14):
        raise CalibFormatError(
            f"{key_place(calib, path, 'D')}: D: expected 4, 5, 8, 12 or 14 distortion coefficients "
            f"(k1 k2 p1 p2 [k3 ...]), got {d.size}"
        )
    if np.abs(d).max() > MAX_DISTORTION_COEFF:
        # QA (session 37): D: 1e300 was taken, and every frame's undistortion then failed ("no valid estimate")
        raise CalibFormatError(
            f"{key_place(calib, path, 'D')}: D: a coefficient of {np.abs(d).max():.6g} is no lens' distortion "
            f"(OpenCV's coefficients of real lenses stay well within +-{MAX_DISTORTION_COEFF:g})"
        )
    return d if d.any() else None


def format_calib_line(key: str, values: Iterable[float]) -> str:
    """One ``KEY: v v v`` line with KITTI's ``%.12e`` formatting."""
    return f"{key}: " + " ".join(f"{float(v):.12e}" for v in values)


def write_calib(path: str | Path, matrices: dict[str, np.ndarray]) -> None:
    """Write ``{key: array}`` as a KITTI calib file (values flattened row-major), whole or not at all.

    A key :func:`read_calib` would not read back, or a NaN or infinite value, raises ValueError.

    :func:`geomono.errors.write_file_atomic`: ``geomono intrinsics`` cut under a size limit left a file without its
    ``D:`` and ``image_size:`` lines, which every command then read as a pinhole camera of that size.
    """
    for key, values in matrices.items():  # what read_calib refuses is not written (P2: nan ... read back as an error)
        m = _KEY_RE.match(str(key))
        if m is None or m.group(1) != key or key == "calib_time":
            raise ValueError(f"write_calib: {key!r} is not a key read_calib reads back")
        if not np.all(np.isfinite(np.asarray(values, dtype=np.float64))):
            raise ValueError(f"write_calib: NaN or infinity in {key!r}")
    lines = [format_calib_line(k, np.asarray(v, dtype=np.float64).ravel()) for k, v in matrices.items()]
    write_file_atomic(path, "\n".join(lines) + "\n")


def calib_from_intrinsics(intr: Intrinsics) -> dict[str, np.ndarray]:
    """A minimal calib dict (``P0``..``P3`` = ``[K | 0]``, ``R0_rect`` = I) for a camera with intrinsics only."""
    P = np.hstack([intr.K, np.zeros((3, 1))])
    return {"P0": P, "P1": P, "P2": P, "P3": P, "R0_rect": np.eye(3)}


# ---------------------------------------------------------------------------------------------- labels
KITTI_CLASSES = (
    "Car",
    "Van",
    "Truck",
    "Pedestrian",
    "Person_sitting",
    "Cyclist",
    "Tram",
    "Misc",
    "DontCare",
)


@dataclass(frozen=True)
class KittiObject:
    """One KITTI object label (or detection, with ``score``).

    Attributes
    ----------
    type : str
        Class name (``Car``, ``Pedestrian``, ``Cyclist``, ``DontCare`` ...).
    truncated : float
        0 (fully in the image) .. 1 (fully out).
    occluded : int
        0 visible, 1 partly, 2 largely occluded, 3 unknown.
    alpha : float
        Observation angle, radians, in [-pi, pi].
    bbox : tuple
        2D box ``(left, top, right, bottom)`` px.
    dimensions : tuple
        ``(h, w, l)`` metres.
    location : tuple
        Bottom centre ``(x, y, z)`` of the box, metres, in the file's frame.
    rotation_y : float
        Heading about the frame's y axis, radians, in [-pi, pi].
    score : float or None
        Detection confidence; None for ground truth.
    """

    type: str
    truncated: float = 0.0
    occluded: int = 0
    alpha: float = -10.0
    bbox: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    dimensions: tuple[float, float, float] = (-1.0, -1.0, -1.0)
    location: tuple[float, float, float] = (-1000.0, -1000.0, -1000.0)
    rotation_y: float = -10.0
    score: float | None = None
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def h(self) -> float:
        """Height, metres."""
        return self.dimensions[0]

    @property
    def w(self) -> float:
        """Width, metres."""
        return self.dimensions[1]

    @property
    def l(self) -> float:
        """Length, metres."""
        return self.dimensions[2]

    def with_(self, **changes) -> KittiObject:
        """A copy with fields replaced."""
        return replace(self, **changes)

    def as_written(self) -> KittiObject:
        """The object as its label line holds it: the fields rounded as :meth:`to_line` writes them.

        What a reader of the file gets back, without the reader's checks (a type with a space, a field past
        :data:`LABEL_FIELD_LIMIT`): ``geomono run`` draws its boxes so, as a resume draws them from the files.
        """
        r2 = lambda v: float(_label_field(v))  # noqa: E731
        return replace(
            self,
            truncated=r2(self.truncated),
            alpha=r2(self.alpha),
            bbox=tuple(r2(v) for v in self.bbox),
            dimensions=tuple(r2(v) for v in self.dimensions),
            location=tuple(r2(v) for v in self.location),
            rotation_y=r2(self.rotation_y),
            score=None if self.score is None else float(_label_score(self.score)),
        )

    def to_line(self) -> str:
        """The label line in KITTI's text format (2 decimals for px and m, like the devkit).

        Raises LabelFormatError for what no reader (this module's, the devkit's) takes back: a NaN or infinite
        field, a field beyond :data:`LABEL_FIELD_LIMIT`, a non-integer ``occluded``, a type that is not one word, a 2D
        box whose left edge is right of its right edge or top below its bottom.
        """
        numbers = (
            self.truncated, self.occluded, self.alpha, *self.bbox, *self.dimensions, *self.location, self.rotation_y
        )  # fmt: skip
        if not all(math.isfinite(v) for v in numbers) or (self.score is not None and not math.isfinite(self.score)):
            raise LabelFormatError(f"a {self.type} label with a NaN or infinite field: {self}")
        # each of these was written, then refused by read_labels (or read as another line)
        if str(self.type).split() != [self.type]:
            raise LabelFormatError(f"a label's type must be one word (KITTI's Person_sitting), got {self.type!r}")
        if any(abs(v) > LABEL_FIELD_LIMIT for v in numbers):
            raise LabelFormatError(f"a {self.type} label with a field beyond +-{LABEL_FIELD_LIMIT:g}: {self}")
        if self.occluded != int(self.occluded):
            raise LabelFormatError(f"a {self.type} label's occluded must be an integer, got {self.occluded}")
        left, top, right, bottom = (float(_label_field(v)) for v in self.bbox)
        if left > right or top > bottom:
            raise LabelFormatError(
                f"a {self.type} label's 2D box has its left edge right of its right or top below bottom: {self}"
            )
        fields = [
            self.type,
            _label_field(self.truncated),
            f"{int(self.occluded)}",
            _label_field(self.alpha),
            *(_label_field(v) for v in self.bbox),
            *(_label_field(v) for v in self.dimensions),
            *(_label_field(v) for v in self.location),
            _label_field(self.rotation_y),
        ]
        if self.score is not None:
            fields.append(_label_score(self.score))
        return " ".join(fields)


def _label_field(value: float) -> str:
    """A label line's number: 2 decimals for px, m and rad, like the devkit (:meth:`KittiObject.to_line`)."""
    return f"{value:.2f}"


def _label_score(score: float) -> str:
    """A label line's score: 4 decimals."""
    return f"{score:.4f}"


#: The largest magnitude of a label's fields but the score: metres, pixels and radians (1e300 overflowed the
#: IoUs; a detection 2e6 m away is still scored).
LABEL_FIELD_LIMIT = 1e12


def parse_label_line(line: str, path: str | Path = "<labels>", lineno: int = 0) -> KittiObject:
    """Parse one label line; errors name the file and line."""
    parts = line.split()
    where = f"{path}:{lineno}"
    if len(parts) not in (15, 16):
        raise LabelFormatError(f"{where}: expected 15 or 16 fields, got {len(parts)}")
    try:
        nums = [float(x) for x in parts[1:]]
    except ValueError:
        raise LabelFormatError(f"{where}: non-numeric field") from None
    if not all(math.isfinite(x) for x in nums):
        raise LabelFormatError(f"{where}: NaN or infinity in a field")
    if any(abs(x) > LABEL_FIELD_LIMIT for x in nums[:14]):  # the score may be any number
        raise LabelFormatError(f"{where}: a field beyond +-{LABEL_FIELD_LIMIT:g} (no box has such metres or pixels)")
    occluded = nums[1]
    if occluded != int(occluded):
        raise LabelFormatError(f"{where}: occluded must be an integer, got {parts[2]}")
    if nums[3] > nums[5] or nums[4] > nums[6]:
        raise LabelFormatError(
            f"{where}: 2D box (left, top, right, bottom) = ({parts[4]}, {parts[5]}, {parts[6]}, {parts[7]}) "
            "has its left edge right of its right edge or its top below its bottom"
        )
    return KittiObject(
        type=parts[0],
        truncated=nums[0],
        occluded=int(occluded),
        alpha=nums[2],
        bbox=(nums[3], nums[4], nums[5], nums[6]),
        dimensions=(nums[7], nums[8], nums[9]),
        location=(nums[10], nums[11], nums[12]),
        rotation_y=nums[13],
        score=nums[14] if len(nums) == 15 else None,
    )


def read_labels(path: str | Path, require_score: bool = False) -> list[KittiObject]:
    """Read a KITTI label file; an empty file is a frame with no objects.

    Parameters
    ----------
    require_score : bool
        For detection files: every line must carry a 16th field, the score.
    """
    path = Path(path)
    text = read_text(path, "label file", LabelFormatError)
    objects = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        obj = parse_label_line(line, path, lineno)
        if require_score and obj.score is None:
            raise LabelFormatError(f"{path}:{lineno}: detection without a score (16th field)")
        objects.append(obj)
    return objects


def write_labels(path: str | Path, objects: Iterable[KittiObject]) -> None:
    """Write objects as a KITTI label file (empty file for no objects), whole or not at all.

    :func:`geomono.errors.write_file_atomic`: a failure part-way leaves the file as it was.
    """
    lines = [o.to_line() for o in objects]
    write_file_atomic(path, "".join(line + "\n" for line in lines))


# ---------------------------------------------------------------------------------------------- attitude.csv
def read_attitude_csv(path: str | Path) -> dict[str, tuple[float, float]]:
    """Ground-truth attitude of generated or perturbed images: ``{frame: (pitch_rad, roll_rad)}``.

    The file (``CONVENTIONS.md``) has the header ``frame,pitch_deg,roll_deg``; ``frame`` is the image's
    stem, once per file; every row has as many fields as the header. Errors name the file and line. A leading
    byte-order mark and CRLF line ends (a spreadsheet's CSV) are accepted.
    """
    import csv

    path = Path(path)
    text = read_text(path, "attitude file", CalibFormatError).removeprefix("\ufeff")  # a spreadsheet's BOM
    rows = list(csv.reader(text.splitlines()))
    if not rows or [c.strip() for c in rows[0][:3]] != ["frame", "pitch_deg", "roll_deg"]:
        raise CalibFormatError(f"{path}:1: expected the header 'frame,pitch_deg,roll_deg'")
    out: dict[str, tuple[float, float]] = {}
    first_line: dict[str, int] = {}
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or not "".join(row).strip():
            continue
        if len(row) != len(rows[0]):  # "000001,1.0,2.0,99" under the three-column header: which is which?
            raise CalibFormatError(
                f"{path}:{lineno}: expected {len(rows[0])} fields as the header has, got {len(row)}: "
                f"{','.join(row)[:60]!r}"
            )
        try:
            pitch, roll = float(row[1]), float(row[2])
        except ValueError:
            raise CalibFormatError(f"{path}:{lineno}: expected 'frame,pitch_deg,roll_deg'") from None
        if not (math.isfinite(pitch) and math.isfinite(roll)):
            raise CalibFormatError(f"{path}:{lineno}: NaN or infinity")
        if abs(pitch) >= 90 or abs(roll) >= 90:  # no camera attitude to a road: 90 read as an error of -89.85
            raise CalibFormatError(f"{path}:{lineno}: pitch and roll must be under 90 degrees, got {pitch:g}, {roll:g}")
        frame = row[0].strip()
        if not frame:  # no image has an empty stem (attitude_csv_row refuses to write one)
            raise CalibFormatError(f"{path}:{lineno}: the frame name is empty")
        if frame in first_line:
            raise CalibFormatError(f"{path}:{lineno}: frame {frame!r} again (first on line {first_line[frame]})")
        first_line[frame] = lineno
        out[frame] = (math.radians(pitch), math.radians(roll))
    return out


def attitude_csv_row(frame: str, pitch_rad: float, roll_rad: float, digits: int = 6) -> str:
    """One ``attitude.csv`` line (degrees, ``digits`` decimals, never ``-0.000000``), with its newline.

    CalibFormatError for a row :func:`read_attitude_csv` would refuse or misread: a NaN or infinite angle, one of
    90 degrees or more, a frame name with a comma, quote or line break, or with spaces around it.
    """
    frame = str(frame)
    if not frame or frame != frame.strip() or any(c in frame for c in ',"\r\n'):
        raise CalibFormatError(f"attitude.csv: frame name {frame!r} cannot be written as a row that reads back")
    for angle in (pitch_rad, roll_rad):
        if not (math.isfinite(angle) and abs(round(math.degrees(angle), digits)) < 90.0):
            raise CalibFormatError(f"attitude.csv: frame {frame}: pitch and roll must be finite and under 90 degrees")
    return f"{frame},{deg_text(pitch_rad, digits)},{deg_text(roll_rad, digits)}\n"


def deg_text(angle_rad: float, digits: int = 6) -> str:
    """An angle in degrees with ``digits`` decimals, never ``-0.000000`` (``+ 0.0`` turns -0.0 into 0.0)."""
    return f"{round(math.degrees(angle_rad), digits) + 0.0:.{digits}f}"


def write_attitude_csv(path: str | Path, rows: Iterable[tuple[str, float, float]]) -> None:
    """Write ``attitude.csv`` from ``(frame, pitch_rad, roll_rad)`` rows (degrees in the file), whole or not at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(
        path, "frame,pitch_deg,roll_deg\n" + "".join(attitude_csv_row(f, p, r, digits=9) for f, p, r in rows)
    )
