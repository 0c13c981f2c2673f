"""Per-frame attitude estimates to calibrate: ``geomono attitude`` / ``geomono run`` JSONL records.

A record (``CONTRACTS.md``) has ``frame`` (the image's stem, e.g. ``000012``), ``valid``, ``pitch_deg``,
``roll_deg``, ``yaw_deg`` and ``*_std_deg``; ``geomono run`` records add ``index`` and ``t_s``. A frame's
pose index is the number its stem ends with (``000012`` -> 12), else the record's ``index``.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geomono.errors import InputError, read_text, strict_json

_TRAILING_INT = re.compile(r"(\d+)$")
_SIGNED_OR_DECIMAL = re.compile(r"[+-]\d+|[+-]?\d*\.\d+")


@dataclass(frozen=True)
class AttitudeEstimates:
    """Per-frame estimates, in input order. Arrays are (N,) float64 radians (NaN where unknown).

    Attributes
    ----------
    frames : tuple of str
        Frame names (stems).
    pose_index : (N,) int64
        Index into the poses file, -1 when the frame name carries none.
    t_s : (N,) float64
        The record's own time stamp (``t_s``), seconds, NaN when absent.
    valid : (N,) bool
        ``valid`` of the record and pitch and roll both finite.
    pitch_rad, roll_rad, yaw_rad, pitch_std_rad, roll_std_rad : (N,) float64
    """

    frames: tuple
    pose_index: np.ndarray
    t_s: np.ndarray
    valid: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    yaw_rad: np.ndarray
    pitch_std_rad: np.ndarray
    roll_std_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.frames)

    def subset(self, mask: np.ndarray) -> AttitudeEstimates:
        """The estimates where ``mask`` (N,) bool is True."""
        mask = np.asarray(mask, dtype=bool)
        return AttitudeEstimates(
            tuple(f for f, m in zip(self.frames, mask) if m),
            *(getattr(self, k)[mask] for k in _ARRAYS),
        )


_ARRAYS = ("pose_index", "t_s", "valid", "pitch_rad", "roll_rad", "yaw_rad", "pitch_std_rad", "roll_std_rad")


#: Digits of the longest frame number taken as a pose index (a longer one is no pose line: it overflowed int64).
MAX_INDEX_DIGITS = 12


def pose_index_of(frame: str, index=None) -> int:
    """Pose index of a frame: the integer its name ends with, else ``index``, else -1.

    Numbers of more than :data:`MAX_INDEX_DIGITS` digits are none.
    """
    frame = str(frame)
    m = None if _SIGNED_OR_DECIMAL.fullmatch(frame) else _TRAILING_INT.search(frame)  # "-5", "12.5": no line 5
    if m and len(m.group(1).lstrip("0")) <= MAX_INDEX_DIGITS:
        return int(m.group(1))
    if isinstance(index, int) and not isinstance(index, bool) and 0 <= index < 10**MAX_INDEX_DIGITS:
        return index
    return -1


#: Largest standard deviation a record may give, degrees: its square must stay finite in the weighted fit.
MAX_STD_DEG = 1e100


def _num(record: dict, key: str, where: str) -> float:
    value = record.get(key)
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: {key!r} must be a number or null, got {value!r}")
    try:
        value = float(value)  # an integer of 400 digits: OverflowError
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):  # JSON's Infinity and NaN (Python reads them) passed every check as "absent"
        raise InputError(f"{where}: {key!r} must be a finite number or null, got {str(record.get(key))[:40]}")
    return value


def estimates_from_records(
    records: Iterable[dict], source: str = "<records>", linenos: list[int] | None = None, raw: bool = False
) -> AttitudeEstimates:
    """Build :class:`AttitudeEstimates` from ``geomono attitude`` records (degrees -> radians).

    ``linenos`` (the file line of each record) makes messages say ``source:line``; else the record number.
    ``raw``: take ``pitch_raw_deg`` / ``roll_raw_deg`` (``geomono run``'s single-frame angles) where a record
    has them, instead of the smoothed ``pitch_deg`` / ``roll_deg``. The stds are those of the angles taken: a
    run's smoothed angles come with ``pitch_smooth_std_deg`` / ``roll_smooth_std_deg``.

    Raises
    ------
    InputError
        A record without ``frame``, a non-numeric angle, or the same frame twice.
    """
    frames, rows, seen, by_index = [], [], {}, {}
    for k, rec in enumerate(records, start=1):
        where = f"{source}:{linenos[k - 1] if linenos else k}"
        if not isinstance(rec, dict) or "frame" not in rec:
            raise InputError(f"{where}: record has no 'frame'")
        if not isinstance(rec["frame"], (str, int)) or isinstance(rec["frame"], bool):
            # 12.5 named pose 5, true pose 1; null was a frame named 'None'
            raise InputError(f"{where}: 'frame' must be a name or an integer, got {json.dumps(rec['frame'])[:40]}")
        frame = str(rec["frame"])
        if frame in seen:
            raise InputError(f"{where}: frame {frame!r} appears twice (first at {source}:{seen[frame][0]})")
        index = pose_index_of(frame, rec.get("index"))
        twin = by_index.get(index) if index >= 0 else None
        if twin is not None:  # "12" and "000012"
            raise InputError(
                f"{where}: frame {frame!r} names pose line {index + 1}, as frame {twin!r} does "
                f"(at {source}:{seen[twin][0]})"
            )
        seen[frame] = (linenos[k - 1] if linenos else k, index)
        if index >= 0:
            by_index[index] = frame
        pk, rk = ("pitch_raw_deg", "roll_raw_deg") if raw and "pitch_raw_deg" in rec else ("pitch_deg", "roll_deg")
        # the stds of the angles taken: a run's pitch_std_deg is its single-frame angle's, the smoothed one's is
        # pitch_smooth_std_deg (the smoothed angles carried the single-frame stds, 10x too large on a steady run)
        smoothed = pk == "pitch_deg" and "pitch_smooth_std_deg" in rec
        psk, rsk = ("pitch_smooth_std_deg", "roll_smooth_std_deg") if smoothed else ("pitch_std_deg", "roll_std_deg")
        pitch, roll = _num(rec, pk, where), _num(rec, rk, where)
        flag = rec.get("valid", True)
        if not isinstance(flag, bool) and flag is not None:  # "false" was read as valid
            raise InputError(f"{where}: 'valid' must be true, false or null, got {flag!r}")
        for name, angle in ((pk, pitch), (rk, roll)):
            # 400 deg was wrapped into a residual, 120 gave a mounting file --mount refuses (geomono.mount)
            if math.isfinite(angle) and abs(angle) >= 90.0:
                raise InputError(f"{where}: {name} {angle:g} is not a camera attitude (|{name}| < 90)")
        for name in (psk, rsk):
            std = _num(rec, name, where)
            # 1e300 overflowed in the weighted fit; a large one is an estimator's "knows little" (the learned
            # net's reach 1e8 deg) and weighs next to nothing
            if math.isfinite(std) and not 0.0 <= std <= MAX_STD_DEG:
                raise InputError(f"{where}: {name} {std:g} is not a standard deviation in degrees (0..{MAX_STD_DEG:g})")
        valid = flag is True and math.isfinite(pitch) and math.isfinite(roll)  # null: not valid, as before
        rows.append(
            (
                index,
                _num(rec, "t_s", where),
                valid,
                math.radians(pitch),
                math.radians(roll),
                math.radians(_num(rec, "yaw_deg", where)),
                math.radians(_num(rec, psk, where)),
                math.radians(_num(rec, rsk, where)),
            )
        )
        frames.append(frame)
    cols = list(zip(*rows)) if rows else [[]] * len(_ARRAYS)
    arrays = [
        np.asarray(cols[0], dtype=np.int64),
        np.asarray(cols[1], dtype=np.float64),
        np.asarray(cols[2], dtype=bool),
        *(np.asarray(c, dtype=np.float64) for c in cols[3:]),
    ]
    return AttitudeEstimates(tuple(frames), *arrays)


def read_estimates_jsonl(path: str | Path, raw: bool = False) -> AttitudeEstimates:
    """Read a ``geomono attitude`` (or ``geomono run`` ``frames.jsonl``) file.

    ``raw``: as in :func:`estimates_from_records`.

    Raises
    ------
    InputError
        Missing file, a line that is not a JSON object, or a bad record; the message names ``file:line``.
    """
    path = Path(path)
    lines = read_text(path, "estimates file").splitlines()
    records = []
    linenos = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        rec = strict_json(line, f"{path}:{lineno}")  # a key given twice, 5000 digits, arrays nested deep
        if not isinstance(rec, dict):
            raise InputError(f"{path}:{lineno}: not a JSON object")
        records.append(rec)
        linenos.append(lineno)
    if not records:
        raise InputError(f"{path}: estimates file holds no records")
    return estimates_from_records(records, str(path), linenos, raw)
