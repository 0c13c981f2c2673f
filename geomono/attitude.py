"""The camera's attitude to the road, as one frame's estimate.

:class:`Attitude` is the result type every estimator returns (classical, learned, given, fused).
Angles in radians per ``CONVENTIONS.md`` (``R_cam_level = Rz(roll) @ Rx(pitch)``); an angle that
could not be observed is ``None`` and ``reason`` says why. Per-frame failure is a result, never an
exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from geomono.rotation import R_cam_level_from_angles


def _deg(x: float | None) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return math.degrees(x)


@dataclass(frozen=True)
class Attitude:
    """One frame's camera attitude to the road.

    Attributes
    ----------
    pitch_rad, roll_rad, yaw_rad : float or None
        Angles, radians; None when unobservable.
    pitch_std_rad, roll_std_rad : float or None
        One-sigma uncertainties, radians.
    valid : bool
        True when pitch and roll are both known.
    reason : str or None
        Why the estimate is invalid or partial (None when nothing is missing).
    horizon : (3,) float64 or None
        Horizon line in pixels, ``hypot(a, b) = 1``.
    vp_forward : (2,) float64 or None
        Forward (road direction) vanishing point, px.
    time_ms : float
        Estimator time for the frame, milliseconds (without reading the file).
    extra : dict
        Estimator-specific diagnostics (numbers of segments, inliers ...); JSON-ready values.
    """

    pitch_rad: float | None = None
    roll_rad: float | None = None
    yaw_rad: float | None = None
    pitch_std_rad: float | None = None
    roll_std_rad: float | None = None
    valid: bool = False
    reason: str | None = None
    horizon: np.ndarray | None = None
    vp_forward: np.ndarray | None = None
    time_ms: float = 0.0
    extra: dict = field(default_factory=dict)

    @classmethod
    def invalid(cls, reason: str, time_ms: float = 0.0, **extra) -> Attitude:
        """A failed estimate that carries its reason."""
        return cls(valid=False, reason=reason, time_ms=time_ms, extra=dict(extra))

    @property
    def R_cam_level(self) -> np.ndarray | None:
        """``Rz(roll) @ Rx(pitch)`` (yaw not included), or None when pitch or roll is unknown."""
        if self.pitch_rad is None or self.roll_rad is None:
            return None
        return R_cam_level_from_angles(self.pitch_rad, self.roll_rad)

    def to_record(self, frame: str, path: str | None) -> dict:
        """The ``geomono attitude`` JSON record (``CONTRACTS.md``); never contains NaN."""

        def vec(x):
            if x is None:
                return None
            arr = np.asarray(x, dtype=np.float64)
            return [float(v) for v in arr] if np.all(np.isfinite(arr)) else None

        return {
            "frame": frame,
            "path": path,
            "valid": bool(self.valid),
            "reason": self.reason,
            "pitch_deg": _deg(self.pitch_rad),
            "roll_deg": _deg(self.roll_rad),
            "yaw_deg": _deg(self.yaw_rad),
            "pitch_std_deg": _deg(self.pitch_std_rad),
            "roll_std_deg": _deg(self.roll_std_rad),
            "horizon": vec(self.horizon),
            "vp_forward": vec(self.vp_forward),
            "time_ms": round(float(self.time_ms), 3),
        }
