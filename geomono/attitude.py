"""The camera's attitude to the road, as one frame's estimate, and the classical estimator.

:class:`Attitude` is the result type every estimator returns (classical, learned, given, fused).
Angles in radians per ``CONVENTIONS.md`` (``R_cam_level = Rz(roll) @ Rx(pitch)``); an angle that
could not be observed is ``None`` and ``reason`` says why. Per-frame failure is a result, never an
exception.

:func:`estimate_attitude` is the classical single-frame estimator: line segments
(:mod:`geomono.segments`) -> three orthogonal vanishing directions through ``K``
(:mod:`geomono.vanishing`) -> ``R_cam_manhattan = R_cam_level @ Ry(yaw)`` -> pitch, roll, yaw, with
standard deviations propagated from the refined rotation's covariance.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geomono.camera import Intrinsics
from geomono.rotation import (
    R_cam_level_from_angles,
    angles_from_R_cam_level,
    horizon_from_angles,
    pitch_yaw_from_vp_forward,
    vp_forward_from_angles,
)


def _deg(x: float | None) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return math.degrees(x)


def json_vector(x) -> list[float] | None:
    """A vector as a record writes it: a list of floats, or None for no vector or one with NaN or inf."""
    if x is None:
        return None
    arr = np.asarray(x, dtype=np.float64)
    return [float(v) for v in arr] if np.all(np.isfinite(arr)) else None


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
        Why the estimate is invalid or partial, or a caveat of a valid one (the classical estimator's "weakly
        observed" roll, the learned one's reading at the edge of its trained range); None otherwise.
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
        """The ``geomono attitude`` JSON record (``CONTRACTS.md``); never contains NaN.

        Beside the contract's fields, where the estimator reports them: ``observed_directions`` (the vanishing
        directions the classical fit observed, of ``lateral``, ``vertical``, ``forward``) and ``roll_source``
        (``vertical``, ``horizontal``: the lateral vanishing point alone, weakly observed, or ``prior``).
        """
        found = {"observed_directions": self.extra.get("observed"), "roll_source": self.extra.get("roll_source")}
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
            "horizon": json_vector(self.horizon),
            "vp_forward": json_vector(self.vp_forward),
            "time_ms": round(float(self.time_ms), 3),
            **{k: v for k, v in found.items() if v is not None},
        }


# ---------------------------------------------------------------------------------------------- estimator
@dataclass(frozen=True)
class AttitudeConfig:
    """Options of the classical estimator.

    Attributes
    ----------
    detector : {"lsd", "fld"}
        Line segment detector (:func:`geomono.segments.detect_segments`). The default is LSD at native
        resolution (the accurate path); :meth:`fast` is FastLineDetector on the half-resolution image
        with every kept segment refined at full resolution, about 3 times faster and less accurate
        (times and errors of both in BENCHMARKS.md).
    downscale : float
        Detect segments on the image resized by this factor (0 < downscale <= 1); segments are mapped
        back to full-resolution pixels, ``K`` is never changed.
    bands : int
        Detect segments in this many horizontal bands at once, one thread each, joining the pieces of
        segments that cross a seam (:func:`geomono.segments.detect_segments`); 1 (the default) is the
        whole image in one call. The result depends on this number, not on the number of cores. With 2,
        LSD takes 21-35 % less time on two cores (the default path 25-31 % less per KITTI frame),
        and the accuracy over five RANSAC seeds stays within their spread, slightly worse on four of five
        benchmark numbers; FLD at half resolution gains nothing (BENCHMARKS.md, ``bench/bands.py``).
    min_length_frac : float
        Shortest segment kept, as a fraction of the image diagonal.
    max_segments : int
        Keep at most this many of the longest segments.
    ransac_iterations, ransac_min_iterations : int
        Hypotheses at most and at least (the adaptive stop lies between).
    ransac_segments : int or None
        Draw and score hypotheses on this many of the longest segments only (None: all).
    ransac_preview : int or None
        Preemptive scoring (Nister, ICCV 2003): score each batch of hypotheses on this many of the
        longest segments first and only the best ``ransac_preview_keep`` of the batch on all segments
        (None: every hypothesis on all). Makes more hypotheses affordable (BENCHMARKS.md).
    ransac_preview_keep : float
        Fraction of each batch kept after the preview, in (0, 1].
    ransac_restarts : int
        Independent RANSAC runs of ``ransac_iterations`` hypotheses each; every winner is refined, and the
        frame that fits all segments best after refinement is kept (:func:`geomono.vanishing.estimate_manhattan`).
        Where a scene admits frames of about equal fit, one run's winner depends on its draw (the pitch of
        KITTI 000012 moved by 0.3 deg between seeds and between warps of 0.01 deg). 4 on the default path,
        1 on the :meth:`fast` one, whose time is its target (a run of its fit took 1.6 of its 7.4 ms a KITTI frame in
        session 28; BENCHMARKS.md).
    seed : int
        Seed of the RANSAC sampling (same image + seed -> same result).
    inlier_px : float
        End-point tolerance of a segment through a vanishing point, full-resolution px.
    min_vp_inliers : int
        Inlier segments a vanishing direction needs to count as observed.
    weight_power : float
        Segment weight ``length ** weight_power`` in the refinement.
    roll_prior_deg, roll_prior_std_deg : float or None, float
        Optional Gaussian prior on roll (e.g. 0 and 1 degree for a dashcam). It is fused with an
        observed roll and used in place of an unobservable one (the record then says so).
    pitch_prior_deg, pitch_prior_std_deg : float or None, float
        The same for pitch (used in place of an unobservable pitch, said so in the reason).
    horizontal_roll_std_deg : float
        Where the fitted frame has no vertical direction, roll rests on the lateral vanishing point alone,
        whose segments may not be lateral world lines (a diamond sign's edges, the car's hood): this model
        error is added in quadrature to that roll's standard deviation, the reason says "weakly observed",
        and with a roll prior such a roll more than 3 standard deviations from it is dropped for the prior.
        2 degrees (3 on the :meth:`fast` path): ``bench/horizontal_roll.py`` on the frames of the dashcam clip
        with all three directions, their vertical segments removed and the frame fitted again, read a median
        error of 1.40 deg against the vertical-based roll (p90 3.3; 1.4826 x median, a Gaussian's std, 2.08; the
        fit's own std 0.23), the fast path 2.04 deg (p90 6.5; 3.02); KITTI's 15 frames 0.87 and 0.93 deg.
    mask_fill : bool
        Drop segments that border exact-zero fill (the black border of a warped image). Real edges along
        exactly black pixels go too (a thresholded 0/255 image kept 2 of 107 segments): off for such images
        (``geomono attitude --no-mask-fill``).
    refine : bool
        Re-fit every kept segment's line to the full-resolution image's edge, to sub-pixel
        (:func:`geomono.segments.refine_segments`); gives back the accuracy a downscaled detection lost.
    tilt_from_vertical : bool
        Also refine the vertical direction on its own inlier segments (no orthogonality) and fuse the
        tilt it gives with the orthogonal frame's by inverse variance (the frame still labels the
        segments and gives yaw); the vertical direction's own ``[pitch, roll]`` goes to
        ``extra["tilt_vertical_rad"]``. False (default): pitch and roll of the orthogonal frame.
    fit_lateral : bool
        Whether the lateral direction's segments take part in the orthogonal fit
        (:func:`geomono.vanishing.estimate_manhattan`).
    complete_vertical : bool
        When the fitted frame observes the forward direction but not the vertical one, search a vertical
        direction orthogonal to the forward one among the remaining segments, and keep that frame where
        both are observed and it fits the segments better (:func:`geomono.vanishing.search_vertical`).
        It acts on a few frames in a hundred, those whose RANSAC winner was pulled off the vertical by
        a lateral family (shadows across the road); on the KITTI warps it cuts the roll error's 90th
        percentile over five seeds from 0.86 to 0.77 deg (default path) and from 1.87 to 1.30 deg (fast
        path), and leaves YUD and the synthetic sets unchanged (BENCHMARKS.md).
    manhattan_model_error : bool
        With ``tilt_from_vertical``: in the fusion of the two tilt estimates, add their disagreement to
        the orthogonal estimate's variance (trusts the vertical direction more where the scene is not
        Manhattan). Worse on KITTI warps (median pitch error 0.23 vs 0.05 deg, BENCHMARKS.md).
    restart_spread : bool
        With ``ransac_restarts > 1``, where the kept frame observes pitch and roll (a vertical direction, or the
        lateral and forward ones): add to each angle's standard deviation, in quadrature, the RMS deviation of
        that angle over the restarts' refined frames from the kept one (:func:`restart_spread`); a std the fit
        could not give stays unknown (None). Where the segments admit frames of about equal fit, the inlier
        geometry of the kept frame alone reports a precision the estimate does not have (KITTI 000012:
        0.033-0.044 deg of pitch std where the restarts' frames lie 0.14-0.92 deg apart and the recovered pitch of
        19 of 20 warps is 0.24-0.62 deg off; BENCHMARKS.md). Every restart counts, however far: their refined
        costs do not tell the right frame from the wrong ones (within 9 % of the kept one's on the frames
        probed, the kept frame the wrong one on one of them), so one start 12 deg away (a KITTI 000014 warp)
        adds 6 deg. The estimate itself does not change.
    """

    detector: str = "lsd"
    downscale: float = 1.0
    bands: int = 1
    min_length_frac: float = 0.015
    max_segments: int = 800
    ransac_iterations: int = 256
    ransac_min_iterations: int = 256
    ransac_segments: int | None = None
    ransac_preview: int | None = None
    ransac_preview_keep: float = 0.125
    ransac_restarts: int = 4
    seed: int = 0
    inlier_px: float = 2.0
    min_vp_inliers: int = 6
    weight_power: float = 2.0
    roll_prior_deg: float | None = None
    roll_prior_std_deg: float = 1.0
    pitch_prior_deg: float | None = None
    pitch_prior_std_deg: float = 1.0
    horizontal_roll_std_deg: float = 2.0
    mask_fill: bool = True
    refine: bool = False
    tilt_from_vertical: bool = False
    fit_lateral: bool = False
    complete_vertical: bool = True
    manhattan_model_error: bool = False
    restart_spread: bool = True

    @classmethod
    def accurate(cls, **overrides) -> AttitudeConfig:
        """The slower, more accurate path (the default): LSD at native resolution, no refinement."""
        return cls(**{"detector": "lsd", "downscale": 1.0, "refine": False, **overrides})

    @classmethod
    def fast(cls, **overrides) -> AttitudeConfig:
        """The fast path: FLD at half resolution, segments refined at full resolution (BENCHMARKS.md).

        1024 RANSAC hypotheses with a 64-segment preview: as fast as 512 scored on every segment, and
        less dependent on the seed.
        """
        fast = {"detector": "fld", "downscale": 0.5, "refine": True}
        fast |= {"ransac_iterations": 1024, "ransac_min_iterations": 1024, "ransac_preview": 64, "ransac_restarts": 1}
        fast |= {"horizontal_roll_std_deg": 3.0}  # its roll from the lateral direction alone is worse
        return cls(**{**fast, **overrides})

    def __post_init__(self) -> None:
        if self.detector not in ("lsd", "fld"):
            raise ValueError(f"AttitudeConfig: detector must be 'lsd' or 'fld', got {self.detector!r}")
        if not (isinstance(self.bands, int) and self.bands >= 1):
            raise ValueError(f"AttitudeConfig: bands must be an integer >= 1, got {self.bands!r}")
        if not (0.0 < self.downscale <= 1.0):
            raise ValueError(f"AttitudeConfig: downscale must be in (0, 1], got {self.downscale}")
        if self.ransac_preview is not None and self.ransac_preview < 3:
            raise ValueError(f"AttitudeConfig: ransac_preview must be None or >= 3, got {self.ransac_preview}")
        if not (0.0 < self.ransac_preview_keep <= 1.0):
            raise ValueError(f"AttitudeConfig: ransac_preview_keep must be in (0, 1], got {self.ransac_preview_keep}")
        counts = {
            "max_segments": (self.max_segments, 1),
            "ransac_iterations": (self.ransac_iterations, 1),
            "ransac_min_iterations": (self.ransac_min_iterations, 1),
            "ransac_restarts": (self.ransac_restarts, 1),
            "min_vp_inliers": (self.min_vp_inliers, 2),  # a vanishing point is the meeting of two lines at least
            "seed": (self.seed, 0),
        }
        if self.ransac_segments is not None:
            counts["ransac_segments"] = (self.ransac_segments, 3)  # a hypothesis needs three segments
        for name, (value, least) in counts.items():
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
                raise ValueError(f"AttitudeConfig: {name} must be an integer >= {least}, got {value!r}")
        for name in ("min_length_frac", "inlier_px", "weight_power"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"AttitudeConfig: {name} must be a finite number >= 0, got {value!r}")
        if not (math.isfinite(self.horizontal_roll_std_deg) and self.horizontal_roll_std_deg >= 0.0):
            raise ValueError(
                f"AttitudeConfig: horizontal_roll_std_deg must be finite and >= 0, got {self.horizontal_roll_std_deg}"
            )
        lo, hi = PRIOR_STD_RANGE_DEG
        for name in ("roll_prior_std_deg", "pitch_prior_std_deg"):
            if not (lo <= getattr(self, name) <= hi):  # 1e-300 and 1e200 overflowed the fusion's weights
                raise ValueError(
                    f"AttitudeConfig: {name} must be in [{lo:g}, {hi:g}] degrees, got {getattr(self, name)}"
                )
        for name, limit in PRIOR_LIMITS_DEG.items():
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and abs(value) < limit):
                raise ValueError(f"AttitudeConfig: {name} must be in (-{limit:g}, {limit:g}) degrees, got {value}")


#: The priors' open ranges, degrees: the angles the estimator can tell apart. The vertical is the direction
#: closest to the image's y axis, so a roll past 45 deg reads as one short of it, and a pitch past 45 deg swaps
#: the vertical and forward directions (a pitch of 46 read -44: a prior of 46 would have been fused with that).
PRIOR_LIMITS_DEG = {"pitch_prior_deg": 45.0, "roll_prior_deg": 45.0}


#: The estimator's domain, degrees: |pitch| and |roll| below this (the vertical is the vanishing direction closest
#: to the image's y axis), |yaw| too (the forward direction is the horizontal one closest to the optical axis).
UPRIGHT_LIMIT_DEG = 45.0
#: The smallest standard deviation reported, in px of the focal length (a noise-free image's fit gives 0).
STD_FLOOR_PX = 0.05

#: The priors' standard deviations, degrees: the closed range a fusion with them can weigh (a smaller one is
#: the prior alone; a wider one than the estimator's domain, :data:`UPRIGHT_LIMIT_DEG`, says nothing and would
#: leave the angle it gives unobservable).
PRIOR_STD_RANGE_DEG = (1e-6, 45.0)


MIN_IMAGE_SIDE_PX = 16


def _fuse(value: float | None, std: float | None, prior: float, prior_std: float) -> tuple[float, float]:
    """Inverse-variance fusion of an estimate with a Gaussian prior (either may be missing)."""
    if value is None:
        return prior, prior_std
    if std is None or not math.isfinite(std) or std <= 0:
        return value, std if std is not None else float("nan")
    w1, w2 = 1.0 / std**2, 1.0 / prior_std**2
    return (w1 * value + w2 * prior) / (w1 + w2), math.sqrt(1.0 / (w1 + w2))


def _fuse_shared(a: float, a_std: float, b: float, b_std: float) -> tuple[float, float]:
    """Inverse-variance weighted mean of two correlated estimates; std of the better one."""
    if not (a_std > 0 and b_std > 0):
        return (a, a_std) if a_std <= b_std else (b, b_std)
    wa, wb = 1.0 / a_std**2, 1.0 / b_std**2
    return (wa * a + wb * b) / (wa + wb), min(a_std, b_std)


def angle_stds(R_cam_manhattan: np.ndarray, cov_rot: np.ndarray | None) -> tuple[float, float, float] | None:
    """Standard deviations of (pitch, roll, yaw), radians, from the rotation's covariance.

    ``angles(R exp([w]x))`` is linearised by central differences (step 1e-6 rad) and the covariance of
    ``w`` is propagated: ``cov_angles = J cov_w J^T``.
    """
    from geomono.vanishing import exp_so3

    if cov_rot is None or not np.all(np.isfinite(cov_rot)):
        return None
    h = 1e-6
    J = np.zeros((3, 3))
    for k in range(3):
        dw = np.zeros(3)
        dw[k] = h
        a_plus = np.array(angles_from_R_cam_level(R_cam_manhattan @ exp_so3(dw)))
        a_minus = np.array(angles_from_R_cam_level(R_cam_manhattan @ exp_so3(-dw)))
        diff = a_plus - a_minus
        diff = (diff + np.pi) % (2 * np.pi) - np.pi
        J[:, k] = diff / (2 * h)
    cov = J @ cov_rot @ J.T
    return tuple(float(math.sqrt(max(c, 0.0))) for c in np.diag(cov))


def observes_tilt(supported) -> bool:
    """Whether a frame of ``supported`` (lateral, vertical, forward) directions gives pitch and roll.

    A vertical direction does, and so do the lateral and forward ones together.
    """
    lat, vert, fwd = (bool(x) for x in supported)
    return vert or (lat and fwd)


def restart_spread(R_kept: np.ndarray, others) -> tuple[float, float] | None:
    """RMS deviation ``(pitch, roll)``, radians, of the restarts' frames from the kept one; None without any.

    ``others`` are :attr:`geomono.vanishing.VanishingResult.other_frames` (frame, supported). A frame counts
    where its pitch and roll are observed (:func:`observes_tilt`);
    the mean of squares runs over those frames and the kept one (whose deviation is 0): with four restarts of
    which one lies ``d`` away, ``d / 2``.
    """
    from geomono.boxes import wrap_angle

    p0, r0, _ = angles_from_R_cam_level(R_kept)
    devs = []
    for R_k, sup in others:
        if observes_tilt(sup):
            p, r, _ = angles_from_R_cam_level(R_k)
            devs.append((p - p0, float(wrap_angle(r - r0))))
    if not devs:
        return None
    rms = np.sqrt(np.sum(np.square(devs), axis=0) / (len(devs) + 1))
    return float(rms[0]), float(rms[1])


def _tilt_from_direction(
    d_down: np.ndarray, cov_d: np.ndarray | None
) -> tuple[float, float, float | None, float | None]:
    """``(pitch, roll, pitch_std, roll_std)`` radians from the down direction ``n_cam`` and its covariance.

    ``n_cam = [-sin r cos p, cos r cos p, sin p]`` (``CONVENTIONS.md``): ``p = asin(n_z)``,
    ``r = atan2(-n_x, n_y)``; the covariance is propagated through the analytic Jacobian.
    """
    n = np.asarray(d_down, dtype=np.float64)
    n = n / np.linalg.norm(n)
    if n[1] < 0:
        n = -n
    pitch = math.asin(float(np.clip(n[2], -1.0, 1.0)))
    roll = math.atan2(-n[0], n[1])
    if cov_d is None:
        return pitch, roll, None, None
    cz = math.sqrt(max(1.0 - n[2] ** 2, 1e-12))
    rxy = n[0] ** 2 + n[1] ** 2
    J = np.array([[0.0, 0.0, 1.0 / cz], [-n[1] / rxy, n[0] / rxy, 0.0]])
    cov = J @ cov_d @ J.T
    return pitch, roll, math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0))


def estimate_attitude(image_bgr: np.ndarray, intr: Intrinsics, config: AttitudeConfig | None = None) -> Attitude:
    """The camera's pitch, roll and yaw to the scene's vertical and road direction, from one image.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR (grey and other depths are accepted too).
    intr : Intrinsics of this image (its ``K`` in pixels of ``image_bgr``); ValueError when they are tagged with
        another image size.
    config : AttitudeConfig, optional.

    Returns
    -------
    Attitude
        Angles in radians per ``CONVENTIONS.md``. Unobservable angles are None with a ``reason``:
        with the forward vanishing point only, roll is unobservable and pitch and yaw come from that point
        (roll taken as 0, or as the prior); with the lateral one only, pitch and roll are unobservable; with
        vertical structure only, yaw is unobservable. With the forward and lateral ones but no vertical, roll
        rests on the lateral one alone: ``reason`` says "weakly observed" and its std carries
        ``horizontal_roll_std_deg`` (``extra["roll_source"]``: ``vertical``, ``horizontal`` or ``prior``).
        An image whose segments or vanishing points chance explains is invalid (``reason`` says which):
        fewer than ``2 min_vp_inliers`` segments that pass the a-contrario alignment test
        (``extra["n_meaningful"]``; with ``cfg.refine``, :func:`select_segments`), or no direction whose
        inlier count stands out from random orientations (``extra["log10_nfa"]`` per direction, below 0 for
        one that does; :func:`geomono.vanishing.direction_log10_nfa`).
        ``extra`` holds the numbers of segments and inliers per direction, and ``stage_ms``, the time
        of each stage (``detect``: grey conversion and segments, ``filter``, ``refine``, ``lift``,
        ``manhattan``: RANSAC and the rotation's refinement, ``angles``), milliseconds.
    """
    from geomono.threads import single_threaded_blas

    check_estimator_arguments(image_bgr, intr, "estimate_attitude")
    t0 = time.perf_counter()
    with single_threaded_blas():  # its matrix products are small; see geomono.threads
        return _estimate_attitude(image_bgr, intr, config or AttitudeConfig(), t0)


def check_estimator_arguments(image, intr, where: str) -> None:
    """TypeError unless ``image`` is an ndarray and ``intr`` an :class:`~geomono.camera.Intrinsics`.

    (A path given as the image read ``valid: false``, "image too small ( px)"; a tuple as the intrinsics an
    AttributeError from deep inside; the learned estimator a numpy ufunc error.)
    """
    if not isinstance(image, np.ndarray):
        hint = " (read it first: geomono.images.read_image)" if isinstance(image, (str, Path)) else ""
        raise TypeError(f"{where}: the image must be a numpy array, got {type(image).__name__}{hint}")
    if not isinstance(intr, Intrinsics):
        raise TypeError(
            f"{where}: the intrinsics must be a geomono.camera.Intrinsics (e.g. Intrinsics.from_K), got "
            f"{type(intr).__name__}"
        )


def select_segments(
    gray: np.ndarray, cfg: AttitudeConfig, stage: Callable[[str], None] | None = None, meaningful: bool = False
) -> tuple:
    """The segments the estimator fits: detected, filtered, and (``cfg.refine``) re-fitted to sub-pixel.

    Kept are the segments at least ``cfg.min_length_frac`` of the image diagonal long that do not border a
    zero fill (``cfg.mask_fill``), at most the ``cfg.max_segments`` longest.

    Parameters
    ----------
    gray : (H, W) uint8 grey image, full resolution.
    stage : called with ``"detect"``, ``"filter"`` and ``"refine"`` as each step ends (the estimator's timing).
    meaningful : also return which segments are meaningful alignments.

    Returns
    -------
    segments : (N, 4) float64, ``(u0, v0, u1, v1)`` full-resolution px.
    n_detected : int, segments the detector found before filtering.
    meaningful : (N,) bool, only with ``meaningful``: the segments that pass the a-contrario alignment test
        (:func:`geomono.segments.alignment_log10_nfa`, ``NFA < 1``). That test runs on the refinement's
        profiles; without ``cfg.refine`` every segment counts (LSD has validated its segments by the same
        test already; FastLineDetector's, a configuration no shipped path uses, are then taken untested).
    """
    from geomono.segments import detect_segments, fill_side_mask, refine_segments, segment_lengths

    stage = stage or (lambda name: None)
    h, w = gray.shape[:2]
    segs = detect_segments(gray, cfg.detector, cfg.downscale, cfg.bands)
    stage("detect")
    n_detected = len(segs)
    lengths = segment_lengths(segs)
    keep = lengths >= cfg.min_length_frac * math.hypot(w, h)
    if cfg.mask_fill and keep.any():
        keep[keep] = ~fill_side_mask(gray, segs[keep])
    segs, lengths = segs[keep], lengths[keep]
    if len(segs) > cfg.max_segments:
        order = np.argsort(-lengths, kind="stable")[: cfg.max_segments]
        segs = segs[np.sort(order)]
    stage("filter")
    ok = np.ones(len(segs), dtype=bool)
    if cfg.refine and len(segs):
        segs, _, log10_nfa = refine_segments(gray, segs, nfa=True)
        ok = log10_nfa < 0.0
        stage("refine")
    return (segs, n_detected, ok) if meaningful else (segs, n_detected)


def manhattan_options(cfg: AttitudeConfig) -> dict:
    """The keyword arguments of :func:`geomono.vanishing.estimate_manhattan` that ``cfg`` sets."""
    return {
        "inlier_px": cfg.inlier_px,
        "max_hypotheses": cfg.ransac_iterations,
        "min_hypotheses": cfg.ransac_min_iterations,
        "min_vp_inliers": cfg.min_vp_inliers,
        "weight_power": cfg.weight_power,
        "fit_lateral": cfg.fit_lateral,
        "complete_vertical": cfg.complete_vertical,
        "ransac_segments": cfg.ransac_segments,
        "preview_segments": cfg.ransac_preview,
        "preview_keep": cfg.ransac_preview_keep,
        "restarts": cfg.ransac_restarts,
    }


def _vp_pitch_std(R_cam_manhattan: np.ndarray, cov_rot: np.ndarray | None, K: np.ndarray, roll: float) -> float | None:
    """Std of the pitch read from the forward vanishing point with a given roll, radians.

    That pitch depends on the fitted frame only through its forward axis: ``pitch(K R exp([w]x) e_z, roll)``
    is linearised in ``w`` (central differences) and ``cov_rot`` propagated. The frame's own pitch std is not
    it: a frame without a vertical turns freely about its forward axis (a fan of lines to one point read roll
    -26 deg), and its pitch std was 0.57-1.0 times this one.
    """
    from geomono.vanishing import exp_so3

    if cov_rot is None or not np.all(np.isfinite(cov_rot)):
        return None

    def pitch_at(w: np.ndarray) -> float:
        p = K @ (R_cam_manhattan @ exp_so3(w))[:, 2]
        return pitch_yaw_from_vp_forward(p[:2] / p[2], K, roll)[0]

    h = 1e-6
    J = np.array([(pitch_at(h * e) - pitch_at(-h * e)) / (2 * h) for e in np.eye(3)])
    var = float(J @ cov_rot @ J)
    return math.sqrt(var) if math.isfinite(var) and var >= 0 else None


def _with_roll_uncertainty(pitch_std: float | None, vp: np.ndarray, K: np.ndarray, roll: float, roll_std: float):
    """``pitch_std`` with the roll's ``roll_std`` carried through ``d pitch / d roll`` at the forward VP."""
    h = 1e-4
    slope = (pitch_yaw_from_vp_forward(vp, K, roll + h)[0] - pitch_yaw_from_vp_forward(vp, K, roll - h)[0]) / (2 * h)
    return math.hypot(pitch_std or 0.0, slope * roll_std)


def _estimate_attitude(image_bgr: np.ndarray, intr: Intrinsics, cfg: AttitudeConfig, t0: float) -> Attitude:
    from geomono.segments import gray8
    from geomono.vanishing import AXES, estimate_manhattan, lift_segments, refine_direction

    def elapsed() -> float:
        return (time.perf_counter() - t0) * 1000.0

    stage_ms: dict[str, float] = {}
    t_stage = t0

    def stage(name: str) -> None:
        """Record the time since the previous stage ended under ``name``."""
        nonlocal t_stage
        t = time.perf_counter()
        stage_ms[name] = round((t - t_stage) * 1000.0, 3)
        t_stage = t

    img = np.asarray(image_bgr)
    if img.ndim >= 2:  # a K of another size's image gave confident, wrong angles
        intr.for_image(img.shape[1], img.shape[0], "estimate_attitude")
    if img.ndim < 2 or min(img.shape[:2]) < MIN_IMAGE_SIDE_PX:
        shape = "x".join(str(x) for x in img.shape[:2][::-1])
        return Attitude.invalid(f"image too small ({shape} px)", elapsed())
    K = intr.K
    segs, n_detected, meaningful = select_segments(gray8(img), cfg, stage, meaningful=True)
    n_meaningful = int(meaningful.sum())
    extra = {
        "n_segments": int(n_detected),
        "n_used": int(len(segs)),
        "n_meaningful": n_meaningful,
        "stage_ms": stage_ms,
    }
    if len(segs) < 2 * cfg.min_vp_inliers:
        return Attitude.invalid(f"too few segments ({len(segs)})", elapsed(), **extra)
    if n_meaningful < 2 * cfg.min_vp_inliers:
        return Attitude.invalid(
            f"too few straight edges: {n_meaningful} of {len(segs)} segments pass the a-contrario alignment test "
            "(the image shows no line structure, e.g. noise)",
            elapsed(),
            **extra,
        )

    rays = lift_segments(segs, K)
    stage("lift")
    rng = np.random.default_rng(cfg.seed)
    vr = estimate_manhattan(rays, rng, meaningful=meaningful, **manhattan_options(cfg))
    stage("manhattan")
    extra["n_hypotheses"] = int(vr.n_hypotheses)
    if not vr.success:
        return Attitude.invalid(vr.reason or "no vanishing points", elapsed(), **extra)
    extra["log10_nfa"] = [round(float(x), 2) for x in vr.log10_nfa]
    best_log10_nfa = float(np.min(vr.log10_nfa))
    if not best_log10_nfa < 0.0:
        # Every direction's inlier count is what random segment orientations give (a-contrario test).
        return Attitude.invalid(
            "no vanishing point stands out from chance: every direction's inlier segments are as many as random "
            f"orientations would give (a-contrario test, best log10 NFA {best_log10_nfa:.1f} >= 0)",
            elapsed(),
            **extra,
        )
    extra.update({f"n_{name}": int(c) for name, c in zip(AXES, vr.counts)})
    extra["observed"] = [name for name, s in zip(AXES, vr.supported) if s]
    extra["vertical_completed"] = bool(vr.vertical_completed)
    lat, vert, fwd = (bool(x) for x in vr.supported)
    R = vr.R_cam_manhattan

    pitch = roll = yaw = None
    pitch_std = roll_std = None
    spread = None  # the restarts' spread (pitch, roll), where the frame observes both
    reasons: list[str] = []
    if observes_tilt(vr.supported):
        pitch, roll, yaw = angles_from_R_cam_level(R)
        stds = angle_stds(R, vr.cov_rot)
        if stds is not None:
            pitch_std, roll_std = stds[0], stds[1]
        extra["roll_source"] = "vertical" if vert else "horizontal"
        if not vert:
            # Roll from the lateral direction alone: its segments need not be lateral world lines.
            floor = math.radians(cfg.horizontal_roll_std_deg)
            roll_std = math.hypot(roll_std, floor) if roll_std is not None else (floor if floor > 0 else None)
            reasons.append("roll from the horizontal vanishing points only, no vertical structure: weakly observed")
        if vert and cfg.tilt_from_vertical:
            L = rays.lengths_px
            d_vert, cov_d = refine_direction(R[:, 1], rays, vr.labels == 1, (L / L.max()) ** cfg.weight_power)
            pv, rv, pv_std, rv_std = _tilt_from_direction(d_vert, cov_d)
            extra["tilt_vertical_rad"] = [pv, rv]
            if (lat or fwd) and pitch_std is not None and pv_std is not None:
                # Two estimates of the tilt: the orthogonal frame's (vanishing points of the horizontal
                # directions included) and the vertical direction's own. Where the scene is not exactly
                # Manhattan they disagree; the more certain one dominates (inverse-variance weights).
                # The two share the vertical segments, so the fused std is not reduced below the better one.
                # With manhattan_model_error: the orthogonal estimate rests on the Manhattan assumption,
                # the vertical one does not, so their disagreement is added to the orthogonal estimate's
                # variance (a model-error term measured on the image itself).
                dp, dr = (pitch - pv, roll - rv) if cfg.manhattan_model_error else (0.0, 0.0)
                pitch, pitch_std = _fuse_shared(pitch, math.hypot(pitch_std, dp), pv, pv_std)
                roll, roll_std = _fuse_shared(roll, math.hypot(roll_std, dr), rv, rv_std)
            else:
                pitch, roll, pitch_std, roll_std = pv, rv, pv_std, rv_std
            extra["tilt_source"] = "fused" if (lat or fwd) else "vertical"
        spread = restart_spread(R, vr.other_frames) if cfg.restart_spread else None
        if spread is not None:
            # How far the other restarts' frames lie: the part of the error the kept frame's inliers do not see.
            extra["restart_spread_rad"] = [round(spread[0], 7), round(spread[1], 7)]
            pitch_std = None if pitch_std is None else math.hypot(pitch_std, spread[0])
            roll_std = None if roll_std is None else math.hypot(roll_std, spread[1])
        if not (lat or fwd):
            yaw = None
            reasons.append("yaw unobservable: vertical structure only, no horizontal vanishing point")
    elif fwd:
        vp = vr.vp_px(K, 2)
        roll_given = 0.0 if cfg.roll_prior_deg is None else math.radians(cfg.roll_prior_deg)
        if vp is not None:
            pitch, yaw = pitch_yaw_from_vp_forward(vp, K, roll_given)
            pitch_std = _vp_pitch_std(R, vr.cov_rot, K, roll_given)
        reasons.append(
            "roll unobservable: one vanishing point only, no vertical structure"
            + ("" if cfg.roll_prior_deg is not None else " (pitch and yaw assume roll 0)")
        )
    else:
        reasons.append("pitch and roll unobservable: only a lateral vanishing point")

    # A std is never below what a pixel's quantisation allows: a noise-free render gave exactly 0, and a prior
    # then counted for nothing.
    std_floor = STD_FLOOR_PX / max(intr.fx, intr.fy)
    pitch_std = None if pitch_std is None else max(pitch_std, std_floor)
    roll_std = None if roll_std is None else max(roll_std, std_floor)
    roll_from_prior = pitch_from_prior = False
    if cfg.roll_prior_deg is not None:
        prior, prior_std = math.radians(cfg.roll_prior_deg), math.radians(cfg.roll_prior_std_deg)
        horizontal = extra.get("roll_source") == "horizontal"
        if roll is not None and horizontal:
            gate = 3.0 * math.hypot(roll_std or 0.0, prior_std)
            if abs(roll - prior) > gate:
                # A lateral family that is not lateral (a diamond sign): the prior's roll instead.
                extra["roll_rejected_rad"] = roll
                reasons = [r for r in reasons if not r.startswith("roll from the horizontal")]
                reasons.append(
                    f"roll from the prior: the horizontal vanishing points' {math.degrees(roll):.1f} deg is more than "
                    f"{math.degrees(gate):.1f} deg (3 std) from it"
                )
                roll = roll_std = None
        roll_from_prior = roll is None
        roll, roll_std = _fuse(roll, roll_std, prior, prior_std)
        if roll_from_prior:
            extra["roll_source"] = "prior"
        vp = vr.vp_px(K, 2) if horizontal else None
        if vp is not None:
            # Pitch and yaw of a frame without a vertical hang on its roll through the forward vanishing point:
            # with the roll the prior moved (or gave), they come again from that point, which stays where it was seen.
            pitch, yaw = pitch_yaw_from_vp_forward(vp, K, roll)
            vp_std = _vp_pitch_std(R, vr.cov_rot, K, roll)
            if vp_std is not None:  # that point's own std replaces the frame's, the restarts' spread kept
                pitch_std = math.hypot(max(vp_std, std_floor), spread[0] if spread is not None else 0.0)
    if not vert and fwd and pitch is not None and roll_std is not None:
        # Without a vertical, pitch hangs on the roll through the forward vanishing point (the lateral one's roll,
        # or the prior's): the roll's uncertainty is the pitch's too, by the slope of that dependence.
        vp = vr.vp_px(K, 2)
        if vp is not None:
            pitch_std = _with_roll_uncertainty(pitch_std, vp, K, roll, roll_std)
    if cfg.pitch_prior_deg is not None:
        pitch_from_prior = pitch is None
        pitch, pitch_std = _fuse(
            pitch, pitch_std, math.radians(cfg.pitch_prior_deg), math.radians(cfg.pitch_prior_std_deg)
        )
        if pitch_from_prior:
            extra["pitch_source"] = "prior"
    if roll_from_prior or pitch_from_prior:
        # An angle a prior gave is no longer unobservable: the reasons say where it came from instead.
        kept = []
        for r in reasons:
            if r.startswith("roll unobservable") and roll_from_prior:
                continue
            if r.startswith("pitch and roll unobservable"):
                if roll_from_prior and pitch_from_prior:
                    continue
                r = r.replace("pitch and roll", "roll" if pitch_from_prior else "pitch", 1)
            kept.append(r)
        reasons = kept
        if roll_from_prior and "roll_rejected_rad" not in extra:
            reasons.append("roll from the prior (one vanishing point only)")
        if pitch_from_prior:
            reasons.append("pitch from the prior")

    # A std wider than the estimator's whole domain says the lines do not fix the angle.
    limit = math.radians(UPRIGHT_LIMIT_DEG)
    for name, std in (("pitch", pitch_std), ("roll", roll_std)):
        if std is not None and std > limit and (pitch if name == "pitch" else roll) is not None:
            reasons.append(f"{name} unobservable: its std {math.degrees(std):.3g} deg exceeds the estimator's domain")
            if name == "pitch":
                pitch = pitch_std = None
            else:
                roll = roll_std = None
    outside = [(n, a) for n, a in (("pitch", pitch), ("roll", roll)) if a is not None and abs(a) >= limit]
    if outside:
        # The vertical is the direction closest to the image's y axis: a reading past 45 deg is a wrong frame.
        extra["outside_domain_deg"] = {n: math.degrees(a) for n, a in outside}
        reasons.append(
            " and ".join(f"{n} {math.degrees(a):.1f} deg" for n, a in outside)
            + f" outside the upright camera's +-{UPRIGHT_LIMIT_DEG:g} deg: no estimate"
        )
        pitch = roll = yaw = pitch_std = roll_std = None
    valid = pitch is not None and roll is not None
    horizon = horizon_from_angles(pitch, roll, K) if valid else None
    vp_forward = None
    if valid and yaw is not None:
        # From the reported angles, as the horizon is: a prior or the vertical's own tilt may have moved them
        # off the fitted frame (CONVENTIONS.md: the forward vanishing point is K R_cam_level Ry(yaw) e_z).
        vp_forward = vp_forward_from_angles(pitch, roll, yaw, K)
    elif fwd and not valid:
        vp_forward = vr.vp_px(K, 2)  # the one observed vanishing point (roll unobservable, no prior)
    stage("angles")
    return Attitude(
        pitch_rad=pitch,
        roll_rad=roll,
        yaw_rad=yaw,
        pitch_std_rad=pitch_std,
        roll_std_rad=roll_std,
        valid=valid,
        reason="; ".join(reasons) if reasons else None,
        horizon=horizon,
        vp_forward=vp_forward,
        time_ms=elapsed(),
        extra=extra,
    )
