"""The learned attitude regressor: a tiny CNN that reads the horizon and the forward vanishing point.

Following MonoEF (Zhou et al., CVPR 2021, Sec. 3.4, eq. 7), the network does not regress the
extrinsic matrix directly: it predicts explicit image features, the horizon (``y_gp``) and the
forward vanishing point (``y_vp``), and a fixed geometric map ``g(y_gp, y_vp)`` turns them into the
camera's pitch and roll. Our ``g`` is the same geometry as the classical estimator
(:func:`geomono.rotation.angles_from_horizon`, :func:`geomono.rotation.pitch_yaw_from_vp_forward`),
written once more in torch (:func:`g_torch`) so that the loss can be taken on the angles; a test
checks that the two agree.

Resolution independence: every input image is first resampled into a *canonical view*, a virtual
camera with fixed intrinsics ``K_net`` (``focal_px`` at the canonical size, principal point at the
canonical centre) that looks along the input camera's optical axis: canonical pixel
``q = K_net @ inv(K) @ p``. This is a pure change of intrinsics (no rotation), so the attitude of the
canonical camera is the attitude of the input camera, whatever the input's resolution or focal
length. The heads are in normalised camera coordinates ``x = (u - cx) / f``:

- ``horizon_offset``: the horizon's ``y`` at ``x = 0`` (``= -tan(pitch) / cos(roll)``),
- ``horizon_slope_rad``: the angle of the horizon to the image rows (``= roll``, for ``fx = fy``),
- ``vp_x``, ``vp_y``: the forward vanishing point,
- ``log_b_pitch``, ``log_b_roll``: log Laplace scales of the pitch and roll errors (degrees).

Torch lives in ``detector/``: ``geomono`` imports this module only lazily, inside the commands that run the
learned regressor (``geomono.cli.common.learned_estimator``).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from detector.infer import atomic_save, load_checkpoint
from geomono.attitude import Attitude
from geomono.camera import Intrinsics
from geomono.errors import DetectorError, first_names
from geomono.rotation import (
    H_cam_level,
    R_cam_level_from_angles,
    angles_from_horizon,
    horizon_from_angles,
    normalize_line,
    pitch_yaw_from_vp_forward,
    vp_forward_from_angles,
)

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "attitude_net.pt"

#: Laplace scale b -> standard deviation: var = 2 b^2.
LAPLACE_STD_PER_B = math.sqrt(2.0)


@dataclass(frozen=True)
class AttitudeNetConfig:
    """Shape of the network and of its canonical view.

    Attributes
    ----------
    width_px, height_px : int
        Canonical view size (the network input), px.
    focal_px : float
        Focal length of the canonical camera, px (square pixels); the view spans
        ``2 atan(width_px / 2 / focal_px)`` horizontally.
    channels : tuple of int
        Output channels of the convolution stages (each followed by 2x2 max pooling but the last).
    hidden : int
        Width of the fully connected layer.
    orientation : bool
        Give the first stage, beside the grey view, its local edge orientation (:func:`orientation_channels`).
    """

    width_px: int = 256
    height_px: int = 80
    focal_px: float = 250.0
    channels: tuple[int, ...] = (8, 16, 32, 64, 64)
    hidden: int = 128
    orientation: bool = False

    @property
    def K_net(self) -> np.ndarray:
        """(3, 3) float64 intrinsics of the canonical camera, principal point at the view's centre."""
        f = float(self.focal_px)
        return np.array([[f, 0.0, (self.width_px - 1) / 2.0], [0.0, f, (self.height_px - 1) / 2.0], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """Plain types only (storable in a ``weights_only`` checkpoint)."""
        d = asdict(self)
        d["channels"] = list(self.channels)
        return d

    def __post_init__(self) -> None:
        # a checkpoint carries one: a focal of the string "250" loaded and failed at the first image, a negative or
        # NaN one read every image as "too little of the network's view"
        def positive_int(name, value):
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")

        for name in ("width_px", "height_px", "hidden"):
            positive_int(name, getattr(self, name))
        f = self.focal_px
        if isinstance(f, bool) or not isinstance(f, (int, float)) or not (math.isfinite(f) and f > 0):
            raise ValueError(f"focal_px must be a positive finite number, got {f!r}")
        if not isinstance(self.orientation, bool):
            raise ValueError(f"orientation must be true or false, got {self.orientation!r}")
        if not isinstance(self.channels, tuple) or not self.channels:
            raise ValueError(f"channels must be a list of positive integers, got {self.channels!r}")
        for c in self.channels:
            positive_int("channels", c)

    @classmethod
    def from_dict(cls, d: dict) -> AttitudeNetConfig:
        """Inverse of :meth:`to_dict`; ValueError for a field of the wrong type or out of range (a damaged file)."""
        d = dict(d)
        if isinstance(d.get("channels"), list):
            d["channels"] = tuple(d["channels"])
        return cls(**d)


# Names of the output channels, in order; scales map the raw outputs to units of order one.
HEADS = ("horizon_offset", "horizon_slope_rad", "vp_x", "vp_y", "log_b_pitch", "log_b_roll")
_HEAD_SCALE = {"horizon_offset": 0.05, "horizon_slope_rad": 0.05, "vp_x": 0.1, "vp_y": 0.05}


# ---------------------------------------------------------------------------------------- geometry
def canonical_homography(K: np.ndarray, cfg: AttitudeNetConfig) -> np.ndarray:
    """``K_net @ inv(K)``: input-image pixels -> canonical-view pixels, (3, 3) float64."""
    return cfg.K_net @ np.linalg.inv(np.asarray(K, dtype=np.float64))


def to_gray_float(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 grey in 0..1 from a BGR or grey uint8 image."""
    img = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return img.astype(np.float32) / 255.0


def prefilter(image: np.ndarray, K: np.ndarray, cfg: AttitudeNetConfig) -> tuple[np.ndarray, np.ndarray]:
    """Downscale an image to about twice the canonical focal length, so the view samples it at half that.

    The pixels are sampled bilinearly with no low-pass first: ``cv2.warpAffine`` has no area mode, and the
    ``INTER_AREA`` flag below gives the same bytes as bilinear (as in :func:`geomono.images.resize`). A true area
    reduction would change the pixels the shipped weights were trained on, so the flag stays as it is and says
    what was asked, not what OpenCV does.

    Parameters
    ----------
    image : (H, W[, C]) uint8.
    K : (3, 3) float64 intrinsics of ``image``.

    Returns
    -------
    image : the downscaled image (unchanged when it is already small enough).
    K : (3, 3) float64 intrinsics of the returned image (pixel map ``u' = s u``).
    """
    K = np.asarray(K, dtype=np.float64)
    s = min(1.0, 2.0 * cfg.focal_px / max(K[0, 0], K[1, 1]))
    if s >= 0.999:
        return image, K
    h, w = image.shape[:2]
    new_w, new_h = max(1, int(round(w * s))), max(1, int(round(h * s)))
    M = np.array([[s, 0.0, 0.0], [0.0, s, 0.0]])
    out = cv2.warpAffine(image, M, (new_w, new_h), flags=cv2.INTER_AREA, borderMode=cv2.BORDER_REPLICATE)
    S = np.diag([s, s, 1.0])
    return out, S @ K


def canonical_view(
    image: np.ndarray, K: np.ndarray, cfg: AttitudeNetConfig, H_pre: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """Resample an image into the canonical view.

    Parameters
    ----------
    image : (H, W) float32 grey (already prefiltered, see :func:`prefilter`).
    K : (3, 3) float64 intrinsics of ``image``.
    H_pre : (3, 3) float64 or None
        A homography applied to ``image`` before the change of intrinsics (training uses it to
        perturb a level image: ``K @ R_cam_level @ inv(K)``).

    Returns
    -------
    view : (height_px, width_px) float32 in 0..1; pixels with no source are 0 (black), as in a
        perturbed image written by ``geomono perturb``.
    border_fraction : float, fraction of the view with no source pixel.
    """
    H = _view_homography(K, cfg, H_pre)
    size = (cfg.width_px, cfg.height_px)
    view = cv2.warpPerspective(image, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return view, float(np.mean(~source_mask(image.shape[:2], K, cfg, H_pre)))


def _view_homography(K: np.ndarray, cfg: AttitudeNetConfig, H_pre: np.ndarray | None) -> np.ndarray:
    H = canonical_homography(K, cfg)
    return H if H_pre is None else H @ H_pre


def source_mask(
    shape: tuple[int, int],
    K: np.ndarray,
    cfg: AttitudeNetConfig,
    H_pre: np.ndarray | None = None,
    valid: np.ndarray | None = None,
) -> np.ndarray:
    """The pixels of :func:`canonical_view` that have a source pixel, as a (height_px, width_px) bool array.

    ``shape`` is the image's (H, W); ``K``, ``cfg`` and ``H_pre`` are as in :func:`canonical_view`; ``valid``, an
    optional (H, W) uint8 mask of the image's pixels that count as a source (default all).
    """
    mask = cv2.warpPerspective(
        np.ones(shape, np.uint8) if valid is None else valid,
        _view_homography(K, cfg, H_pre),
        (cfg.width_px, cfg.height_px),
        flags=cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
    )
    return mask > 0


def targets_from_angles(pitch_rad: float, roll_rad: float, yaw_rad: float = 0.0) -> dict[str, float]:
    """The geometric heads' true values for an attitude ``Rz(roll) @ Rx(pitch) @ Ry(yaw)``.

    Normalised coordinates (``x = (u - cx) / f``): ``horizon_offset = -tan(pitch) / cos(roll)``,
    ``horizon_slope_rad = roll``, ``(vp_x, vp_y) = d[:2] / d[2]`` with ``d = R_cam_level Ry(yaw) e_z``.
    """
    from geomono.rotation import R_cam_level_from_angles

    d = R_cam_level_from_angles(pitch_rad, roll_rad, yaw_rad)[:, 2]
    return {
        "horizon_offset": -math.tan(pitch_rad) / math.cos(roll_rad),
        "horizon_slope_rad": roll_rad,
        "vp_x": float(d[0] / d[2]),
        "vp_y": float(d[1] / d[2]),
    }


def g_torch(heads: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """MonoEF's ``g(y_gp, y_vp)``: horizon and forward VP (normalised coords) -> pitch, roll, yaw (rad).

    The horizon ``y = y0 + tan(theta) x`` is the image of the road normal
    ``n = [-sin r cos p, cos r cos p, sin p]`` (``CONVENTIONS.md``: ``l = K^-T n``), so
    ``roll = theta`` and ``pitch_h = atan(-y0 cos r)``. The forward VP gives
    ``d = Rz(r)^T [x, y, 1]`` and ``pitch_vp = atan2(-d_y, d_z)``, ``yaw = atan2(d_x, hypot(d_y, d_z))``
    (:func:`geomono.rotation.pitch_yaw_from_vp_forward`). Pitch is the mean of the two.

    Parameters
    ----------
    heads : dict of (B,) tensors, the geometric heads of :data:`HEADS`.

    Returns
    -------
    dict with (B,) tensors ``pitch_rad``, ``roll_rad``, ``yaw_rad``, ``pitch_h_rad``, ``pitch_vp_rad``.
    """
    roll = heads["horizon_slope_rad"]
    c, s = torch.cos(roll), torch.sin(roll)
    pitch_h = torch.atan(-heads["horizon_offset"] * c)
    x, y = heads["vp_x"], heads["vp_y"]
    dx, dy = c * x + s * y, -s * x + c * y
    pitch_vp = torch.atan(-dy)  # atan2(-d_y, d_z) with d_z = 1 > 0
    yaw = torch.atan2(dx, torch.sqrt(dy * dy + 1.0))
    return {
        "pitch_rad": 0.5 * (pitch_h + pitch_vp),
        "roll_rad": roll,
        "yaw_rad": yaw,
        "pitch_h_rad": pitch_h,
        "pitch_vp_rad": pitch_vp,
    }


# ---------------------------------------------------------------------------------------- network
#: Energy floor of :func:`orientation_channels`: a gradient of about 0.01 a pixel (2.5 grey levels).
ORIENTATION_EPS = 1e-4


def orientation_channels(x: torch.Tensor, sigma_px: float = 1.5) -> torch.Tensor:
    """Local edge orientation of grey views, from the structure tensor.

    ``J = G_sigma * [[gx^2, gx gy], [gx gy, gy^2]]`` with Sobel gradients per pixel (image axes, y down).
    Where the gradients point along ``phi`` (an edge runs across them) the first two channels are
    ``c cos(2 phi)`` and ``c sin(2 phi)``, with ``c`` the coherence (1 on a straight edge, 0 where the
    gradients point every way): a double angle, so that an edge and its reverse read the same, and about
    free of the edge's contrast where its energy is well above the floor. The third is the edge energy,
    ``log10(J_xx + J_yy + eps) / 2 + 1``: -1 at the floor ``eps`` (:data:`ORIENTATION_EPS`), 0 for gradients
    of 0.1 a pixel.

    Parameters
    ----------
    x : (B, 1, H, W) float32 views in 0..1.

    Returns
    -------
    (B, 3, H, W) float32.
    """
    k = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], dtype=x.dtype) / 8.0
    sobel = torch.stack([k, k.T])[:, None]  # (2, 1, 3, 3): d/dx, d/dy
    g = nn.functional.conv2d(nn.functional.pad(x, (1, 1, 1, 1), mode="replicate"), sobel)
    gx, gy = g[:, :1], g[:, 1:]
    r = max(1, int(math.ceil(2.5 * sigma_px)))
    t = torch.arange(-r, r + 1, dtype=x.dtype)
    w = torch.exp(-0.5 * (t / sigma_px) ** 2)
    w = w / w.sum()
    prods = torch.cat([gx * gx, gx * gy, gy * gy], dim=1)
    pad = nn.functional.pad(prods, (r, r, r, r), mode="replicate")
    j = nn.functional.conv2d(pad, w.view(1, 1, 1, -1).expand(3, 1, 1, -1).contiguous(), groups=3)
    j = nn.functional.conv2d(j, w.view(1, 1, -1, 1).expand(3, 1, -1, 1).contiguous(), groups=3)
    jxx, jxy, jyy = j[:, :1], j[:, 1:2], j[:, 2:]
    energy = jxx + jyy + ORIENTATION_EPS
    return torch.cat([(jxx - jyy) / energy, 2.0 * jxy / energy, 0.5 * torch.log10(energy) + 1.0], dim=1)


class AttitudeNet(nn.Module):
    """Conv stages (3x3 conv, BatchNorm, ReLU, 2x2 max pool after all but the last) -> flatten -> FC -> the heads.

    The fully connected head keeps where in the view a feature lies (a horizon is a position, which
    global pooling would throw away), as in the paper's AlexNet-style ``f^vo``.
    """

    def __init__(self, cfg: AttitudeNetConfig = AttitudeNetConfig()):
        super().__init__()
        self.cfg = cfg
        layers: list[nn.Module] = []
        c_in = 4 if cfg.orientation else 1
        n = len(cfg.channels)
        for i, c_out in enumerate(cfg.channels):
            layers += [nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
            if i < n - 1:
                layers.append(nn.MaxPool2d(2))
            c_in = c_out
        self.features = nn.Sequential(*layers)
        down = 2 ** (n - 1)
        flat = cfg.channels[-1] * (cfg.height_px // down) * (cfg.width_px // down)
        self.head = nn.Sequential(
            nn.Flatten(), nn.Dropout(0.2), nn.Linear(flat, cfg.hidden), nn.ReLU(inplace=True), nn.Linear(cfg.hidden, 6)
        )

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``x``: (B, 1, H, W) float32 canonical views, 0..1. Returns a dict of (B,) tensors, :data:`HEADS`.

        ``log_b_*`` are log Laplace scales of the angle errors in degrees.
        """
        inputs = x - 0.5
        if self.cfg.orientation:
            inputs = torch.cat([inputs, orientation_channels(x)], dim=1)
        out = self.head(self.features(inputs))  # (B, 6)
        heads = {}
        for i, name in enumerate(HEADS):
            scale = _HEAD_SCALE.get(name)
            heads[name] = out[:, i] * scale if scale is not None else out[:, i] - 1.0
        return heads


#: The log Laplace scales (degrees) the loss trains: outside them the head has no gradient, so an output past the
#: top (a std over 1.41 e^3 = 28 deg) is no reading; under the bottom the std floor holds (``min_std_deg``).
LOG_B_RANGE = (-5.0, 3.0)


def laplace_nll_deg(pred_rad: torch.Tensor, true_rad: torch.Tensor, log_b_deg: torch.Tensor) -> torch.Tensor:
    """Laplace negative log likelihood (without ``log 2``) of angle errors in degrees, (B,) tensor."""
    err_deg = torch.rad2deg(pred_rad - true_rad).abs()
    log_b = log_b_deg.clamp(*LOG_B_RANGE)
    return err_deg * torch.exp(-log_b) + log_b


# ---------------------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: str | Path, model: AttitudeNet, meta: dict | None = None) -> None:
    """Write the state dict, the config and JSON-like metadata (loadable with ``weights_only=True``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_save({"state_dict": model.state_dict(), "config": model.cfg.to_dict(), "meta": meta or {}}, path)


def load_model(path: str | Path) -> AttitudeNet:
    """Load an :class:`AttitudeNet` checkpoint (``torch.load(weights_only=True)``), in eval mode.

    Raises
    ------
    DetectorError
        When the file is missing or is not an attitude-net checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise DetectorError(f"{path}: attitude-net weights not found")
    try:
        ckpt = load_checkpoint(path)
        model = AttitudeNet(AttitudeNetConfig.from_dict(ckpt["config"]))
        model.load_state_dict(ckpt["state_dict"])
    except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is one user-facing error
        # one line: torch's weights-only refusal runs to five lines, and advises weights_only=False
        import pickle

        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        if isinstance(exc, pickle.UnpicklingError):
            first = "not a torch checkpoint of tensors and plain values; torch refuses to unpickle it"
        raise DetectorError(f"{path}: not an attitude-net checkpoint ({type(exc).__name__}: {first})") from None
    bad = [name for name, t in model.state_dict().items() if t.is_floating_point() and not torch.isfinite(t).all()]
    if bad:  # every image would read "the network's output is not finite"
        raise DetectorError(f"{path}: the attitude-net weights are not finite ({first_names(bad)})")
    model.eval()
    return model


# ---------------------------------------------------------------------------------------- inference
@dataclass(frozen=True)
class LearnedEstimatorConfig:
    """Inference options.

    Attributes
    ----------
    flip_average : bool
        Also run the mirrored view (roll and yaw negated) and average the two predictions.
    max_border_fraction : float
        A view with more pixels outside the input image than this is a failed estimate. Training saw views with
        up to 4 % border (the 1-deg warps of its real frames); on centred crops of the 15 KITTI frames with calib
        (a review, session 24) the reading moved by a median 0.2 deg at 10-30 % border, with the roll's largest
        change 0.7 deg at 10 %, 1.0 at 20 % and 1.3-1.5 at 30 %, so 0.25.
        Uniformly black rows and columns at the image's edges (letterbox and pillarbox bars) count as outside it.
    min_std_deg : float
        Floor on the reported standard deviations, degrees.
    min_view_segments : int
        A view with fewer meaningful straight segments than this shows no structure the network could read: a
        failed estimate ("no line structure"), not the network's prior. Counted by :func:`view_segment_count`
        (FastLineDetector on the view at half size, each segment's a-contrario test on the full view).
        Measured counts (a one-off measurement, session 22): KITTI object 15 frames with calib 5-19, KITTI
        odometry and tracking 7 frames 7-14, YUD 51 images 6-37, dashcam stills 14 (both folders, an assumed
        60-degree field of view) 4-11, synthetic frames 30 of set 3 7-18; uniform grey and colour noise and
        random 8-px blocks, 10 seeds each, 0 (FastLineDetector alone: 2-10, 0-1 and 13-23). Over whole benchmark
        folders (the same session), the fewest in a view: compare's 60 warped held-out KITTI frames 3, set 3's
        1800 originals and its 1800 perturbed frames 4, the 150-frame synthetic drive 5, YUD 7; but 40 warps
        of each of the 15 KITTI frames (pitch and roll ~ N(0, 1 deg)) went down to 1 on the forest road 000013
        (median 5.5 there, 7.5-15.5 elsewhere). So one meaningful segment is enough: an image without structure
        holds none (the test expects fewer than one there), and a real frame with one is read. The count
        costs about 1.3 ms a KITTI frame on the AMD VM (0.35 ms without the test). 0 turns the check off.
    view_segment_px : float
        Shortest counted segment, px of the half-size view (FastLineDetector's own shortest is 10).
    trained_range_deg : float
        The attitudes the shipped weights were trained on reach +-5 deg (``attitude_train --max-deg``). A reading
        of pitch or roll within ``edge_margin_deg`` of it or past it is still reported, with a ``reason`` that the
        tilt may be larger: beyond the range the network saturates (on synthetic frames tilted by 8 deg, true
        pitches of 12-15 deg read 2 deg), so such a reading is a lower bound at best. A saturated reading mostly
        lies well inside the range, and then carries no reason: the network cannot tell it (a 12.0-deg pitch read
        1.4 deg with a 0.7-deg std, session 28's audit). Each estimate carries it (``extra["trained_range_deg"]``):
        :func:`geomono.compare.fuse_frame` leaves out a reading of an angle that another input puts beyond it.
    edge_margin_deg : float
        See ``trained_range_deg``.
    """

    flip_average: bool = True
    max_border_fraction: float = 0.25
    min_std_deg: float = 0.05
    min_view_segments: int = 1
    view_segment_px: float = 10.0
    trained_range_deg: float = 5.0
    edge_margin_deg: float = 1.0


class LearnedAttitudeEstimator:
    """The learned regressor behind ``geomono attitude --method learned``.

    ``estimate(image_bgr, intr) -> Attitude``, like :func:`geomono.attitude.estimate_attitude`.
    """

    def __init__(
        self, model: AttitudeNet, config: LearnedEstimatorConfig = LearnedEstimatorConfig(), threads: int | None = 1
    ):
        """``threads``: torch threads while the network runs (restored after each call; None: leave as is).

        The network is tiny: one thread takes about 40 ms a frame on a loaded 2-core machine, where
        torch's default of one thread per core took over a second (spinning workers fight for the cores).
        """
        self.model = model.eval()
        self.cfg = model.cfg
        self.config = config
        self.threads = threads

    @classmethod
    def from_weights(cls, path: str | Path = DEFAULT_WEIGHTS, **kwargs) -> LearnedAttitudeEstimator:
        """Load the weights at ``path`` (default: the shipped ``detector/weights/attitude_net.pt``)."""
        return cls(load_model(path), **kwargs)

    def views(self, image_bgr: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, float]:
        """The canonical view of an image: ((H, W) float32, border fraction)."""
        view, border, _ = self._view(image_bgr, intr)
        return view, border

    def _view(self, image_bgr: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, float, np.ndarray]:
        """The canonical view, its border fraction, and the view's pixels that have a source (bool (H, W)).

        Uniformly black bars at the image's edges (:func:`black_bars`, of the prefiltered image) are no more a
        source than the area outside the image: they count in the border, not as the scene. The view itself is
        resampled from the whole image as always (the bars are black there as the fill is).
        """
        small, K_small = prefilter(image_bgr, intr.K, self.cfg)
        view, _ = canonical_view(to_gray_float(small), K_small, self.cfg)
        h, w = small.shape[:2]
        top, bottom, left, right = black_bars(small)
        valid = np.zeros((h, w), np.uint8)
        valid[top : h - bottom, left : w - right] = 1
        inside = source_mask((h, w), K_small, self.cfg, valid=valid)
        return view, float(np.mean(~inside)), inside

    @torch.no_grad()
    def predict_heads(self, views: np.ndarray) -> dict[str, np.ndarray]:
        """Run the network on (B, H, W) float32 views; flip-averaged heads as (B,) float64 arrays."""
        previous = torch.get_num_threads()
        if self.threads is not None and self.threads != previous:
            torch.set_num_threads(self.threads)
        try:
            return self._predict_heads(views)
        finally:
            if torch.get_num_threads() != previous:
                torch.set_num_threads(previous)

    def _predict_heads(self, views: np.ndarray) -> dict[str, np.ndarray]:
        x = torch.from_numpy(np.ascontiguousarray(views, dtype=np.float32))[:, None]
        heads = {k: v.double().numpy() for k, v in self.model(x).items()}
        if self.config.flip_average:
            # Mirroring the view about its centre column (the principal point) negates roll and yaw:
            # horizon slope and vp_x change sign, the offset at the centre and vp_y do not.
            hf = {k: v.double().numpy() for k, v in self.model(torch.flip(x, dims=[3])).items()}
            sign = {"horizon_slope_rad": -1.0, "vp_x": -1.0}
            heads = {k: 0.5 * (heads[k] + sign.get(k, 1.0) * hf[k]) for k in heads}
        return heads

    def estimate(self, image_bgr: np.ndarray, intr: Intrinsics) -> Attitude:
        """Pitch, roll (and yaw) of the camera that took ``image_bgr`` ((H, W, 3) uint8 BGR).

        ``horizon`` and ``vp_forward`` of the result are in the input image's pixels. The angles come
        from :func:`geomono.rotation.angles_from_horizon` (pitch from the horizon, roll) and
        :func:`geomono.rotation.pitch_yaw_from_vp_forward` (pitch from the VP, yaw) on the canonical
        camera; pitch is the mean of the two, as in :func:`g_torch`.
        """
        from geomono.attitude import check_estimator_arguments
        from geomono.images import to_bgr8

        check_estimator_arguments(image_bgr, intr, "LearnedAttitudeEstimator.estimate")
        t0 = time.perf_counter()
        image_bgr = to_bgr8(image_bgr)  # grey, 16-bit, float and 4-channel images as the command line reads them
        intr = intr.for_image(image_bgr.shape[1], image_bgr.shape[0], "LearnedAttitudeEstimator.estimate")
        if int(image_bgr.max()) == int(image_bgr.min()) <= 2:
            return Attitude.invalid(
                "no line structure in the image (it is uniformly black)", time_ms=0.0, view_segments=0
            )
        view, border, inside = self._view(image_bgr, intr)
        if border > self.config.max_border_fraction:
            return Attitude.invalid(
                f"image covers too little of the network's view ({100 * (1 - border):.0f}%)",
                time_ms=(time.perf_counter() - t0) * 1e3,
                border_fraction=border,
            )
        n_lines = None
        if self.config.min_view_segments > 0:
            n_lines = view_segment_count(
                view, self.config.view_segment_px, view_magnification(intr.K, self.cfg), inside=inside
            )
        if n_lines is not None and n_lines < self.config.min_view_segments:
            return Attitude.invalid(
                f"no line structure in the image ({n_lines} meaningful straight segments in the network's view)",
                time_ms=(time.perf_counter() - t0) * 1e3,
                border_fraction=border,
                view_segments=n_lines,
            )
        heads = {k: float(v[0]) for k, v in self.predict_heads(view[None]).items()}
        if not all(math.isfinite(v) for v in heads.values()) or (
            max(heads["log_b_pitch"], heads["log_b_roll"]) > LOG_B_RANGE[1]
        ):
            return Attitude.invalid(  # a scale past what the loss trains (e^1e4 overflowed, too)
                "the network's output is not finite or out of range",
                time_ms=(time.perf_counter() - t0) * 1e3,
                border_fraction=border,
            )
        att = attitude_from_heads(heads, intr.K, self.cfg, self.config.min_std_deg)
        edge = self.config.trained_range_deg - self.config.edge_margin_deg
        readings = {"pitch": math.degrees(att.pitch_rad), "roll": math.degrees(att.roll_rad)}
        at_edge = tuple(a for a, deg in readings.items() if abs(deg) >= edge)
        reason = None
        if at_edge:  # (the message named neither the angle nor its sign)
            said = " and ".join(f"{a} {readings[a]:+.1f} deg" for a in at_edge)
            reason = (
                f"{said}: at the edge of the +-{self.config.trained_range_deg:g} deg the network was trained on, "
                "where it saturates: the tilt may be larger, or the reading wrong"
            )
        return Attitude(
            pitch_rad=att.pitch_rad,
            roll_rad=att.roll_rad,
            yaw_rad=att.yaw_rad,
            pitch_std_rad=att.pitch_std_rad,
            roll_std_rad=att.roll_std_rad,
            valid=True,
            reason=reason,
            horizon=att.horizon,
            vp_forward=att.vp_forward,
            time_ms=(time.perf_counter() - t0) * 1e3,
            extra={
                **att.extra,
                "border_fraction": border,
                "view_segments": n_lines,
                "trained_range_deg": self.config.trained_range_deg,  # a fusion leaves a reading past it out
                "at_range_edge": at_edge,  # and one at its edge, where another input measures the angle
            },
        )


def black_bars(image: np.ndarray, max_level: int = 2) -> tuple[int, int, int, int]:
    """Rows at the top and bottom and columns at the left and right that are uniformly black (letterbox bars).

    ``(top, bottom, left, right)`` counts of the edge rows and columns whose pixels (every channel) all have one
    value, at most ``max_level`` (a dark night sky varies, a bar or a warp's fill does not); an image black
    throughout gives ``top`` = its height.
    """
    h, w = image.shape[:2]
    img = image.reshape(h, w, -1)
    by_row = img.reshape(h, -1)
    rmax = by_row.max(axis=1)
    rows = (rmax <= max_level) & (by_row.min(axis=1) == rmax)
    if rows.all():
        return h, 0, 0, 0
    cmax, cmin = img.max(axis=0).max(axis=-1), img.min(axis=0).min(axis=-1)  # reduce over rows first: fast
    cols = (cmax <= max_level) & (cmin == cmax)

    def run(flags: np.ndarray) -> int:  # the leading run of True (argmax finds the first False)
        return len(flags) if flags.all() else int(np.argmax(~flags))

    return run(rows), run(rows[::-1]), run(cols), run(cols[::-1])


def view_segment_count(
    view: np.ndarray, min_length_px: float, magnification: float = 1.0, inside: np.ndarray | None = None
) -> int:
    """Meaningful straight segments in a canonical view ((H, W) float32 in 0..1): line structure, not chance.

    ``inside``: the view's pixels that have a source (:func:`source_mask`); a segment counts only when its
    quarter, mid and three-quarter points lie at least 3 px inside them. The edge between the image and the
    black fill outside it is a straight line too: with it counted, a blank image narrower than the view read
    as valid.

    FastLineDetector finds the segments on the view at half size (one ``cv2.pyrDown``: about a third of its time
    on the full view); those at least ``min_length_px`` long there are counted when they pass the a-contrario
    alignment test on the full view (:func:`geomono.segments.refine_segments` with ``nfa``, ``NFA < 1``, as the
    classical estimator tests its segments). FastLineDetector alone finds 2-10 segments in uniform grey noise.
    The test takes the gradient orientations of samples one pixel apart as independent, so where the view
    enlarges its source (``magnification`` view pixels per source pixel, :func:`view_magnification`) the samples
    are that far apart.
    """
    from geomono.segments import detect_segments, refine_segments, segment_lengths

    def to_uint8(v: np.ndarray) -> np.ndarray:
        return np.clip(v * 255.0 + 0.5, 0, 255).astype(np.uint8)

    segs = detect_segments(to_uint8(cv2.pyrDown(view)), "fld")
    segs = segs[segment_lengths(segs) >= min_length_px]
    if inside is not None and len(segs):
        core = cv2.erode(inside.astype(np.uint8), np.ones((7, 7), np.uint8), borderType=cv2.BORDER_CONSTANT) > 0
        h, w = core.shape
        keep = np.ones(len(segs), bool)
        for t in (0.25, 0.5, 0.75):
            pts = 2.0 * (segs[:, :2] + t * (segs[:, 2:] - segs[:, :2]))  # full-view pixels (pyrDown halves)
            u = np.clip(np.rint(pts[:, 0]).astype(int), 0, w - 1)
            v = np.clip(np.rint(pts[:, 1]).astype(int), 0, h - 1)
            keep &= core[v, u]
        segs = segs[keep]
    if len(segs) == 0:
        return 0
    full = to_uint8(view)
    # pyrDown's output pixel u is centred on the view's pixel 2 u (its 5x5 kernel is centred there).
    step = max(1.0, float(magnification))
    _, _, log10_nfa = refine_segments(full, 2.0 * segs, step_px=step, min_samples=2, nfa=True)
    return int(np.sum(log10_nfa < 0.0))


def view_magnification(K: np.ndarray, cfg: AttitudeNetConfig) -> float:
    """View pixels per source pixel: the canonical focal over the focal of the image it is resampled from.

    Below 1 the view shrinks its source (:func:`prefilter` first brings it to twice the canonical focal, so 0.5
    at most of the time); above 1 it enlarges an image with a focal length under ``cfg.focal_px``.
    """
    f = max(float(K[0, 0]), float(K[1, 1]))
    return cfg.focal_px / min(f, 2.0 * cfg.focal_px)


@torch.no_grad()
def border_probe(model: AttitudeNet, image_bgr: np.ndarray, K: np.ndarray, angle_deg: float = 2.0) -> dict:
    """Does the network read a warp from the black border it leaves? One image, pitch and roll in turn.

    The image is warped about its optical centre by ``+angle_deg`` and ``-angle_deg`` of one angle (as
    ``geomono perturb`` and the training do, black where there is no source) and the network's reading of
    that angle is differenced between the two. Once with each warp's own border, once with both views
    blacked out where either warp has no source: a border shared by the pair says nothing about the warp,
    so a net that reads the scene gives the same difference both times, and one that reads the border's
    shape gives about 0 the second time. (A view wide enough to show the image's edge shows the warp in
    that edge's slope; warped frames alone then cannot tell the two apart.)

    Parameters
    ----------
    model : the network, in eval mode.
    image_bgr : (H, W[, 3]) uint8 image, unwarped.
    K : (3, 3) float64 intrinsics of ``image_bgr``.

    Returns
    -------
    dict ``{angle: (own, shared)}`` for ``"pitch"`` and ``"roll"``: the read differences in degrees (the
    applied one is ``2 angle_deg``), and ``"border_fraction"``: the largest fraction of a view without source.
    """
    cfg = model.cfg
    small, K_small = prefilter(image_bgr, K, cfg)
    grey = to_gray_float(small)
    out: dict = {"border_fraction": 0.0}
    a = math.radians(angle_deg)
    for name, signs in (("pitch", ((a, 0.0), (-a, 0.0))), ("roll", ((0.0, a), (0.0, -a)))):
        views, masks = [], []
        for p, r in signs:
            H = H_cam_level(K_small, R_cam_level_from_angles(p, r))
            view, border = canonical_view(grey, K_small, cfg, H_pre=H)
            views.append(view)
            masks.append(source_mask(grey.shape, K_small, cfg, H_pre=H))
            out["border_fraction"] = max(out["border_fraction"], border)
        shared = masks[0] & masks[1]
        x = torch.from_numpy(np.stack(views + [v * shared for v in views]))[:, None]
        read = np.degrees(g_torch(model(x))[f"{name}_rad"].double().numpy())
        out[name] = (float(read[0] - read[1]), float(read[2] - read[3]))
    return out


def attitude_from_heads(heads: dict[str, float], K: np.ndarray, cfg: AttitudeNetConfig, min_std_deg: float) -> Attitude:
    """Decode one frame's heads into an :class:`Attitude` in the pixels of an image with intrinsics ``K``.

    Uses the project's numpy geometry on the canonical camera ``K_net``. The record's ``horizon`` and
    ``vp_forward`` are those of the reported angles in the input image (``CONVENTIONS.md``), as the classical
    estimator's are; the network's own horizon and vanishing point, carried to the input image by
    ``H = K_net @ inv(K)`` (``l_in = H^T l_net``, ``p_in = H^-1 p_net``), go to ``extra["horizon_net"]`` and
    ``extra["vp_forward_net"]`` (they differ because pitch is the mean of the two readings).
    """
    K_net = cfg.K_net
    f, cx, cy = K_net[0, 0], K_net[0, 2], K_net[1, 2]
    # horizon through (cx, cy + f * y0) with direction (cos t, sin t): normal (-sin t, cos t)
    t = heads["horizon_slope_rad"]
    u0, v0 = cx, cy + f * heads["horizon_offset"]
    line_net = np.array([-math.sin(t), math.cos(t), math.sin(t) * u0 - math.cos(t) * v0])
    pitch_h, roll = angles_from_horizon(line_net, K_net)
    vp_net = np.array([cx + f * heads["vp_x"], cy + f * heads["vp_y"]])
    pitch_vp, yaw = pitch_yaw_from_vp_forward(vp_net, K_net, roll)
    H = canonical_homography(K, cfg)
    line_in = normalize_line(H.T @ line_net)
    line_in = line_in if line_in[1] >= 0 else -line_in
    p = np.linalg.solve(H, np.array([vp_net[0], vp_net[1], 1.0]))
    std_p = max(min_std_deg, LAPLACE_STD_PER_B * math.exp(heads["log_b_pitch"]))
    std_r = max(min_std_deg, LAPLACE_STD_PER_B * math.exp(heads["log_b_roll"]))
    pitch = 0.5 * (pitch_h + pitch_vp)
    return Attitude(
        pitch_rad=pitch,
        roll_rad=roll,
        yaw_rad=yaw,
        pitch_std_rad=math.radians(std_p),
        roll_std_rad=math.radians(std_r),
        valid=True,
        horizon=horizon_from_angles(pitch, roll, K),
        vp_forward=vp_forward_from_angles(pitch, roll, yaw, K),
        extra={
            "pitch_horizon_deg": math.degrees(pitch_h),
            "pitch_vp_deg": math.degrees(pitch_vp),
            "horizon_net": line_in.tolist(),
            "vp_forward_net": (p[:2] / p[2]).tolist(),
        },
    )


def load_default_estimator(weights: str | Path | None = None, **kwargs) -> LearnedAttitudeEstimator:
    """The estimator with the shipped weights (or ``weights``), for ``geomono attitude --method learned``.

    Raises
    ------
    DetectorError
        When the weights are missing or unreadable.
    """
    return LearnedAttitudeEstimator.from_weights(DEFAULT_WEIGHTS if weights is None else weights, **kwargs)


@functools.lru_cache(maxsize=1)
def _default_estimator() -> LearnedAttitudeEstimator:
    return load_default_estimator()


def estimate_attitude(image_bgr: np.ndarray, intr: Intrinsics) -> Attitude:
    """The shipped learned estimator on one image (weights loaded once per process).

    Same signature as :func:`geomono.attitude.estimate_attitude` without its config; this is what
    ``geomono attitude --method learned`` calls.
    """
    return _default_estimator().estimate(image_bgr, intr)
