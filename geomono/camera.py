"""Pinhole intrinsics: from KITTI matrices, numbers or a field of view; resize, crop; project, unproject.

Convention: pixel ``(u, v)`` = (column, row), centre of the top-left pixel at ``(0, 0)``;
``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``. Points are in the ``cam`` frame, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from geomono.errors import CameraError

#: Plausible focal lengths in units of the image's side along them: a field of view under 179.8 deg and over 0.0057.
FOCAL_RANGE_SIDES = (1e-3, 1e4)
#: Plausible focal lengths in pixels where the image size is not known.
FOCAL_RANGE_PX = (1e-3, 1e9)


def _points(values, n: int, who: str) -> np.ndarray:
    """``values`` as (N, n) float64: one point of ``n`` coordinates, (n,), or a stack of them, (N, n).

    Any other shape is an error: reshaped, a (3, 4) stack of homogeneous points read as four meaningless ones.
    """
    X = np.asarray(values, dtype=np.float64)
    if X.shape == (n,):
        return X.reshape(1, n)
    if X.ndim != 2 or X.shape[1] != n:
        raise ValueError(f"{who}: expected ({n},) or (N, {n}) coordinates, got shape {X.shape}")
    return X


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera intrinsics, optionally with the image size they belong to.

    Attributes
    ----------
    fx, fy : float
        Focal lengths, px. Finite and positive.
    cx, cy : float
        Principal point, px.
    width, height : int or None
        Image size, px, when known.
    assumed : bool
        True when the values were assumed (from a default field of view), not measured.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    assumed: bool = False

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
                raise CameraError(f"intrinsics: {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.fx <= 0 or self.fy <= 0:
            raise CameraError(f"intrinsics: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None:
                # NaN raised a bare ValueError from int(), 1242.9 was cut to 1242 and the string '1242' taken
                whole = isinstance(value, (int, np.integer)) or (
                    isinstance(value, (float, np.floating)) and math.isfinite(value) and value == int(value)
                )
                if isinstance(value, (bool, np.bool_)) or not whole:
                    raise CameraError(f"intrinsics: {name} must be a whole number of pixels, got {value!r}")
                if int(value) <= 0:
                    raise CameraError(f"intrinsics: {name} must be positive, got {value}")
                object.__setattr__(self, name, int(value))
        self._check_focal_plausible()
        self._check_principal_point_plausible()

    def _check_principal_point_plausible(self) -> None:
        """Refuse a principal point no crop of a camera's image has (it overflows the geometry downstream).

        With the size known: within ``FOCAL_RANGE_SIDES[1]`` times the width and the height of the image (a crop
        can put it outside, not ten thousand images away); without it, within ``FOCAL_RANGE_PX[1]`` px.
        """
        for name, side in (("cx", self.width), ("cy", self.height)):
            limit = FOCAL_RANGE_SIDES[1] * side if side is not None else FOCAL_RANGE_PX[1]
            c = getattr(self, name)
            if abs(c) > limit:
                where = "an image of unknown size" if side is None else f"a {self.width}x{self.height} image"
                raise CameraError(
                    f"intrinsics: {name}={c:.6g} px is no camera's principal point for {where}; "
                    f"expected within {limit:.6g} px of the origin"
                )

    def _check_focal_plausible(self) -> None:
        """Refuse focal lengths no pinhole camera has (they overflow the geometry downstream).

        With the size known: ``fx`` within ``FOCAL_RANGE_SIDES`` times the width and ``fy`` times the
        height (a field of view between 179.8 and 0.0057 deg on that axis); without it, or for an assumed
        camera (:meth:`from_fov` checks its own view), within ``FOCAL_RANGE_PX``.
        """
        for name, side in (("fx", self.width), ("fy", self.height)):
            relative = side is not None and not self.assumed
            lo, hi = (FOCAL_RANGE_SIDES[0] * side, FOCAL_RANGE_SIDES[1] * side) if relative else FOCAL_RANGE_PX
            f = getattr(self, name)
            if not lo <= f <= hi:
                if relative:
                    axis = "horizontal" if name == "fx" else "vertical"
                    view = math.degrees(2 * math.atan(side / (2 * f)))
                    where = f"a {self.width}x{self.height} image, a {axis} field of view of {view:.4g} deg"
                else:
                    where = "an image of unknown size" if side is None else f"a {self.width}x{self.height} image"
                raise CameraError(
                    f"intrinsics: {name}={f:.6g} px is no pinhole camera's for {where}; "
                    f"expected {lo:.6g} to {hi:.6g} px"
                )

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_K(cls, K: np.ndarray, width: int | None = None, height: int | None = None) -> Intrinsics:
        """From a 3x3 camera matrix (skew must be zero)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise CameraError(f"intrinsics: K must be 3x3, got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise CameraError("intrinsics: K contains NaN or infinity")
        if abs(K[0, 1]) > 1e-6 * max(abs(K[0, 0]), 1.0):
            raise CameraError("intrinsics: skewed cameras are not supported")
        if abs(K[2, 2]) < 1e-12:
            raise CameraError("intrinsics: K[2, 2] is zero")
        K = K / K[2, 2]
        # K[1, 0] in pixels (against the focal length), the last row per pixel of offset (against 1)
        if abs(K[1, 0]) > 1e-6 * max(abs(K[1, 1]), 1.0) or max(abs(K[2, 0]), abs(K[2, 1])) > 1e-6:
            # e.g. a transposed K: cx and cy in the last row would be read as 0
            raise CameraError("intrinsics: K must be upper triangular [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    @classmethod
    def from_P(cls, P: np.ndarray, width: int | None = None, height: int | None = None) -> Intrinsics:
        """From a KITTI 3x4 projection matrix (``P2``): ``K = P[:, :3]``."""
        P = np.asarray(P, dtype=np.float64)
        if P.shape != (3, 4):
            raise CameraError(f"intrinsics: P must be 3x4, got shape {P.shape}")
        return cls.from_K(P[:, :3], width, height)

    @classmethod
    def from_fov(cls, hfov_deg: float, width: int, height: int) -> Intrinsics:
        """Assumed intrinsics from a horizontal field of view, principal point at the image centre.

        ``fx = fy = (W / 2) / tan(hfov / 2)``; the result is marked ``assumed``.
        """
        if not (math.isfinite(hfov_deg) and 0.0 < hfov_deg < 180.0):
            raise CameraError(f"intrinsics: field of view must be in (0, 180) degrees, got {hfov_deg}")
        widest, narrowest = (math.degrees(2.0 * math.atan(1.0 / (2.0 * k))) for k in FOCAL_RANGE_SIDES)
        if not narrowest <= hfov_deg <= widest:
            raise CameraError(
                f"intrinsics: a field of view of {hfov_deg} deg is no pinhole camera's "
                f"({narrowest:.2g} to {widest:.4g})"
            )
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(f, f, (width - 1) / 2.0, (height - 1) / 2.0, width, height, assumed=True)

    @classmethod
    def from_string(cls, text: str, width: int | None = None, height: int | None = None) -> Intrinsics:
        """From ``"fx,fy,cx,cy"`` (as the ``--intrinsics`` flag takes it)."""
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != 4:
            raise CameraError(f"intrinsics: expected 'fx,fy,cx,cy', got {text!r}")
        try:
            fx, fy, cx, cy = (float(p) for p in parts)
        except ValueError:
            raise CameraError(f"intrinsics: expected four numbers 'fx,fy,cx,cy', got {text!r}") from None
        return cls(fx, fy, cx, cy, width, height)

    # ------------------------------------------------------------------ views
    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix, float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def K_inv(self) -> np.ndarray:
        """The inverse of :attr:`K`, float64."""
        return np.array(
            [[1.0 / self.fx, 0.0, -self.cx / self.fx], [0.0, 1.0 / self.fy, -self.cy / self.fy], [0.0, 0.0, 1.0]]
        )

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width, height)`` px, or None when unknown."""
        if self.width is None or self.height is None:
            return None
        return (self.width, self.height)

    def with_size(self, width: int, height: int) -> Intrinsics:
        """The same intrinsics, tagged with an image size."""
        return replace(self, width=width, height=height)

    def for_image(self, width: int, height: int, who: str) -> Intrinsics:
        """These intrinsics tagged with a ``width x height`` px image's size; ValueError if tagged with another.

        ``K`` belongs to its image's size: the intrinsics of a half-size image, re-tagged, put a frame's angles and
        boxes off without a word. ``who`` names the caller in the message.
        """
        if self.width is not None and self.size != (width, height):
            raise ValueError(
                f"{who}: the intrinsics are for a {self.width}x{self.height} px image, this one is {width}x{height} "
                "px (Intrinsics.resized_to gives those of another size)"
            )
        return self.with_size(width, height)

    # ------------------------------------------------------------------ image operations
    def scaled(self, sx: float, sy: float | None = None) -> Intrinsics:
        """Intrinsics of the image resized by ``(sx, sy)``.

        Per ``CONVENTIONS.md``: ``fx, cx`` scale by ``sx`` and ``fy, cy`` by ``sy``, i.e. the pixel
        map ``u' = sx u``. ``cv2.resize`` maps pixel centres as ``u' = sx (u + 0.5) - 0.5``, which
        differs by ``0.5 (sx - 1)`` px; :func:`geomono.images.resize` warps with ``u' = sx u`` exactly.
        """
        sy = sx if sy is None else sy
        for s in (sx, sy):
            if not (isinstance(s, (int, float, np.integer, np.floating)) and math.isfinite(s) and s > 0):
                raise CameraError(f"intrinsics: a resize factor must be a finite positive number, got {s!r}")
        width = None if self.width is None else int(round(self.width * sx))
        height = None if self.height is None else int(round(self.height * sy))
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=self.cx * sx,
            cy=self.cy * sy,
            width=width,
            height=height,
        )

    def resized_to(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the image resized to ``(width, height)`` px; needs a known size."""
        if self.size is None:
            raise CameraError("intrinsics: cannot resize intrinsics with an unknown image size")
        return self.scaled(width / self.width, height / self.height)

    def cropped(self, u0: int, v0: int, width: int | None = None, height: int | None = None) -> Intrinsics:
        """Intrinsics of the crop whose top-left pixel is ``(u0, v0)`` of this image."""
        return replace(self, cx=self.cx - u0, cy=self.cy - v0, width=width, height=height)

    # ------------------------------------------------------------------ geometry
    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project points to pixels.

        Parameters
        ----------
        points_cam : (N, 3) float64, cam frame, metres. Points must have ``z > 0`` to be meaningful.

        Returns
        -------
        (N, 2) float64 pixels ``(u, v)``.
        """
        X = _points(points_cam, 3, "project")
        z = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.fx * X[:, 0] / z + self.cx
            v = self.fy * X[:, 1] / z + self.cy
        return np.stack([u, v], axis=1)

    def unproject(self, pixels: np.ndarray, depth_m: np.ndarray | float = 1.0) -> np.ndarray:
        """Lift pixels to cam-frame points at the given depths (z, metres).

        Parameters
        ----------
        pixels : (N, 2) float64 ``(u, v)`` px.
        depth_m : float or (N,) float64, depth z of each point, metres.

        Returns
        -------
        (N, 3) float64 points in the cam frame.
        """
        uv = _points(pixels, 2, "unproject")
        z = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (uv.shape[0],))
        x = (uv[:, 0] - self.cx) / self.fx * z
        y = (uv[:, 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], axis=1)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit viewing rays of pixels, (N, 3) float64 in the cam frame."""
        d = self.unproject(pixels, 1.0)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def to_dict(self) -> dict:
        """A JSON-ready record of the intrinsics (names with their unit, px, as CONTRACTS.md asks)."""
        return {
            "fx_px": self.fx,
            "fy_px": self.fy,
            "cx_px": self.cx,
            "cy_px": self.cy,
            "width_px": self.width,
            "height_px": self.height,
            "assumed": self.assumed,
        }
