"""The camera's calibrated mounting attitude (its rest pose) and each frame's deviation from it.

A mounting file is JSON written by ``geomono calibrate --mount-out FILE`` and read by ``--mount FILE``:

```
{"format": "geomono-mount", "version": 1,
 "pitch_deg": 0.8, "roll_deg": -0.3, "yaw_deg": 0.4,
 "pitch_std_deg": 0.02, "roll_std_deg": 0.02, ...}
```

``pitch_deg`` and ``roll_deg`` (required) are the camera's attitude to the road when the car is at rest on
level ground, ``R_cam_level_rest = Rz(roll) @ Rx(pitch)`` (``CONVENTIONS.md``); ``yaw_deg`` (optional, may be
null) is the camera's yaw to the direction of travel. Any other field is kept but not interpreted.

A frame's deviation from the rest pose is the rotation from the rest camera to the frame's camera,
``R_cam_rest = R_cam_level @ R_cam_level_rest.T`` (since ``X_cam = R_cam_level X_level`` and
``X_rest = R_cam_level_rest X_level``), decomposed as ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``. For small angles
it is the difference of the angles.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geomono.attitude import UPRIGHT_LIMIT_DEG, Attitude
from geomono.errors import GeomonoError, read_text, strict_json, write_file_atomic
from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level

MOUNT_FORMAT = "geomono-mount"
MOUNT_VERSION = 1


class MountFileError(GeomonoError):
    """A mounting file that is missing or cannot be used."""


@dataclass(frozen=True)
class Mount:
    """A camera's mounting attitude (rest pose).

    Attributes
    ----------
    pitch_rad, roll_rad : float
        Rest attitude to the road, radians, ``R_cam_level_rest = Rz(roll) @ Rx(pitch)``.
    yaw_rad : float or None
        Yaw to the direction of travel, radians, when known.
    pitch_std_rad, roll_std_rad : float or None
        One-sigma uncertainty of the calibration, radians.
    extra : dict
        Every other field of the file (residuals, sources ...), JSON-ready.
    """

    pitch_rad: float
    roll_rad: float
    yaw_rad: float | None = None
    pitch_std_rad: float | None = None
    roll_std_rad: float | None = None
    extra: dict = field(default_factory=dict)

    @property
    def R_cam_level_rest(self) -> np.ndarray:
        """``Rz(roll) @ Rx(pitch)``, (3, 3) float64 (level -> rest camera)."""
        return R_cam_level_from_angles(self.pitch_rad, self.roll_rad)

    def to_dict(self) -> dict:
        """The mounting file's JSON object (degrees, strict JSON values)."""

        def deg(x):
            return None if x is None or not math.isfinite(x) else math.degrees(x)

        out = {
            "format": MOUNT_FORMAT,
            "version": MOUNT_VERSION,
            "convention": "R_cam_level_rest = Rz(roll) @ Rx(pitch); X_cam = R_cam_level @ X_level (CONVENTIONS.md)",
            "pitch_deg": deg(self.pitch_rad),
            "roll_deg": deg(self.roll_rad),
            "yaw_deg": deg(self.yaw_rad),
            "pitch_std_deg": deg(self.pitch_std_rad),
            "roll_std_deg": deg(self.roll_std_rad),
        }
        for key, value in self.extra.items():
            out.setdefault(key, value)
        return out


_KNOWN = {"format", "version", "convention", "pitch_deg", "roll_deg", "yaw_deg", "pitch_std_deg", "roll_std_deg"}


def _angle(obj: dict, key: str, path: Path, required: bool) -> float | None:
    value = obj.get(key)
    if value is None:
        if required:
            raise MountFileError(f"{path}: mounting file has no {key!r}")
        return None
    shown = repr(value)
    try:  # (an integer too large for a float overflowed into a traceback)
        number = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else math.nan
    except OverflowError:
        number, shown = math.nan, "a number beyond any float"
    if not math.isfinite(number):
        raise MountFileError(f"{path}: {key!r} must be a finite number of degrees, got {shown}")
    if abs(number) >= 90.0:
        what = "a standard deviation of a mounting angle" if key.endswith("_std_deg") else "a camera mounting attitude"
        raise MountFileError(f"{path}: {key!r} = {value} degrees is not {what}")
    if key in ("pitch_deg", "roll_deg") and abs(number) >= UPRIGHT_LIMIT_DEG:
        # (a pitch of 89.9 was taken: every frame then deviated from it by some 90 degrees, as no estimate reaches it)
        raise MountFileError(
            f"{path}: {key!r} = {value} degrees lies outside the upright camera's +-{UPRIGHT_LIMIT_DEG:g} degrees "
            "that geomono estimates"
        )
    return math.radians(number)


def mount_from_dict(obj: dict, path: str | Path = "<mount>") -> Mount:
    """Parse a mounting file's JSON object; raises :class:`MountFileError` naming ``path``."""
    path = Path(path)
    if not isinstance(obj, dict):
        raise MountFileError(f"{path}: mounting file must hold a JSON object")
    fmt = obj.get("format", MOUNT_FORMAT)
    if fmt != MOUNT_FORMAT:
        raise MountFileError(f"{path}: not a geomono mounting file (format {fmt!r})")
    version = obj.get("version", MOUNT_VERSION)
    if version != MOUNT_VERSION or isinstance(version, bool):  # (true == 1 in Python)
        raise MountFileError(f"{path}: mounting file version {version!r}, this geomono reads {MOUNT_VERSION}")
    stds = {name: _angle(obj, f"{name}_std_deg", path, False) for name in ("pitch", "roll")}
    for name, std in stds.items():
        if std is not None and std < 0:
            raise MountFileError(f"{path}: {name}_std_deg must be >= 0, got {math.degrees(std):g}")
    return Mount(
        pitch_rad=_angle(obj, "pitch_deg", path, True),
        roll_rad=_angle(obj, "roll_deg", path, True),
        yaw_rad=_angle(obj, "yaw_deg", path, False),
        pitch_std_rad=stds["pitch"],
        roll_std_rad=stds["roll"],
        extra={k: v for k, v in obj.items() if k not in _KNOWN},
    )


def read_mount(path: str | Path) -> Mount:
    """Read a mounting file (``--mount FILE``).

    Raises
    ------
    MountFileError
        Missing file, invalid JSON, a key given twice, missing or non-numeric ``pitch_deg`` / ``roll_deg``, a
        negative std.
    """
    path = Path(path)
    text = read_text(path, "mounting file", MountFileError)
    obj = strict_json(text, path, MountFileError)
    return mount_from_dict(obj, path)


def write_mount(path: str | Path, mount: Mount) -> None:
    """Write a mounting file (strict, indented JSON), whole or not at all.

    MountFileError, and nothing written, for a mount :func:`read_mount` would refuse (a NaN pitch was written as
    ``null`` and read back as "no 'pitch_deg'"; a pitch of 2 rad as 114.6 degrees, refused).
    """
    path = Path(path)
    text = json.dumps(mount.to_dict(), indent=2, allow_nan=False) + "\n"
    try:
        mount_from_dict(json.loads(text), path)
    except MountFileError as exc:
        raise MountFileError(f"cannot write a mounting file that would not read back: {exc}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(path, text)


@dataclass(frozen=True)
class MountDeviation:
    """A frame's attitude relative to the camera's rest pose (radians; None where unobservable)."""

    pitch_rad: float | None
    roll_rad: float | None
    yaw_rad: float | None

    def to_fields(self) -> dict:
        """``{"pitch_dev_deg", "roll_dev_deg", "yaw_dev_deg"}`` for a JSON record."""

        def deg(x):
            return None if x is None or not math.isfinite(x) else math.degrees(x)

        return {
            "pitch_dev_deg": deg(self.pitch_rad),
            "roll_dev_deg": deg(self.roll_rad),
            "yaw_dev_deg": deg(self.yaw_rad),
        }


def deviation_from_mount(attitude: Attitude, mount: Mount) -> MountDeviation:
    """A frame's deviation from the calibrated mounting attitude (the camera's rest pose).

    ``R_cam_rest = R_cam_level @ R_cam_level_rest.T`` decomposed as ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``;
    the yaw deviation is ``yaw - yaw_rest`` when both are known. A frame without pitch or roll gives
    all-None (a result, not an error).
    """
    R = attitude.R_cam_level
    if R is None:
        return MountDeviation(None, None, None)
    pitch, roll, _ = angles_from_R_cam_level(R @ mount.R_cam_level_rest.T)
    yaw = None
    if attitude.yaw_rad is not None and mount.yaw_rad is not None and math.isfinite(attitude.yaw_rad):
        yaw = math.remainder(attitude.yaw_rad - mount.yaw_rad, 2 * math.pi)
    return MountDeviation(pitch, roll, yaw)


def deviation_fields(record: dict, mount: Mount) -> dict:
    """``pitch_dev_deg``, ``roll_dev_deg``, ``yaw_dev_deg`` for a ``geomono attitude`` JSON record.

    For commands that hold records rather than :class:`Attitude` objects (``geomono run``'s smoothed angles).
    """

    def rad(key):
        v = record.get(key)
        return None if v is None or not math.isfinite(v) else math.radians(v)

    att = Attitude(pitch_rad=rad("pitch_deg"), roll_rad=rad("roll_deg"), yaw_rad=rad("yaw_deg"))
    return deviation_from_mount(att, mount).to_fields()
