"""Frozen configuration of the detector: classes, network sizes, encodings, input geometry, training.

Every field carries its unit in its name; the camera intrinsics are never part of a config, they are
an input of the model (``K``) at every call.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

#: The detector's classes, in heatmap channel order.
CLASSES = ("Car", "Pedestrian", "Cyclist")

#: Mean (h, w, l) metres per class, near the KITTI training-set means other monocular detectors use: Car and
#: Pedestrian are MonoDLE's ``cls_mean_size`` (Ma et al., CVPR 2021) rounded, its Cyclist is (1.74, 0.60, 1.76).
#: Kept as they are: the shipped weights were trained with them.
DIM_MEANS_M = ((1.53, 1.63, 3.88), (1.76, 0.66, 0.84), (1.73, 0.58, 1.77))


@dataclass(frozen=True)
class ModelConfig:
    """Network and encoding configuration.

    Attributes
    ----------
    classes : tuple of str
        Heatmap channels, in order.
    stem_channels : int
        Channels of the stride-2 stem.
    stage_channels : tuple of int
        Channels of the residual stages at strides 4, 8, 16, 32.
    stage_blocks : tuple of int
        Residual blocks per stage (after the strided one).
    neck_channels : int
        Channels of the upsampling neck at every stride down to 4.
    head_channels : int
        Channels of the 3x3 conv of each head branch.
    stride : int
        Output stride of the heads (4).
    orientation : str
        Which orientation head decodes ``alpha``: ``"multibin"`` (Mousavian et al., CVPR 2017) or
        ``"sincos"`` (SMOKE). Both heads are trained; this only picks the decoded one.
    num_bins : int
        Bins of the multi-bin head.
    dim_means_m : tuple
        (h, w, l) metres per class; dimensions are encoded as log offsets from them.
    depth_ref_m : float
        Depth prior: the depth head predicts ``log(z_norm / depth_ref_m)``.
    focal_ref_px : float
        Reference focal length: depth is normalised as ``z_norm = z * focal_ref_px / fy`` so that the
        same apparent size means the same target whatever the camera or the resize.
    max_objects : int
        Detections kept per image (top-k of the heatmap peaks), and targets per image in training.
    depth_uncertainty : bool
        The regression branch also predicts ``log b``, the scale of a Laplace distribution of the depth
        code's error (so ``b`` is its expected absolute error, about ``|dz| / z``), trained by the
        Laplace negative log-likelihood (MonoDLE, Ma et al., CVPR 2021) on the detached error: it does not
        pull the depth output towards its error, but the features the two share (the branch's 3x3 conv and
        the backbone) learn from it too. The decoder multiplies each heatmap score by the 3D
        confidence ``exp(-b z)``, ``b z`` being the expected depth error in metres (GUPNet, Lu et al.,
        ICCV 2021: score = 2D confidence x depth confidence). Weights files written before this
        field existed have no such channel and load with ``False``.
    keypoint_shift_px : float
        The keypoint's cell is ``floor((u + shift) / stride)`` (:func:`detector.encoding.encode_keypoint`):
        0.5, each pixel the centre of its span, a rule symmetric under the mirror ``u' = W - 1 - u`` (session
        28); weights files written before this field existed were trained with 0, ``floor(u / stride)``, and
        load with it, so they decode as they were trained.
    """

    classes: tuple[str, ...] = CLASSES
    stem_channels: int = 16
    stage_channels: tuple[int, ...] = (24, 48, 96, 160)
    stage_blocks: tuple[int, ...] = (1, 1, 1, 1)
    neck_channels: int = 48
    head_channels: int = 48
    stride: int = 4
    orientation: str = "multibin"
    num_bins: int = 2
    dim_means_m: tuple[tuple[float, float, float], ...] = DIM_MEANS_M
    depth_ref_m: float = 20.0
    focal_ref_px: float = 360.0
    max_objects: int = 50
    depth_uncertainty: bool = True
    keypoint_shift_px: float = 0.5

    def __post_init__(self) -> None:
        if self.keypoint_shift_px not in (0.0, 0.5):
            raise ValueError(f"keypoint_shift_px must be 0 or 0.5, got {self.keypoint_shift_px!r}")
        if self.orientation not in ("multibin", "sincos"):
            raise ValueError(f"orientation must be 'multibin' or 'sincos', got {self.orientation!r}")
        if len(self.dim_means_m) != len(self.classes):
            raise ValueError("dim_means_m needs one (h, w, l) per class")
        if len(self.stage_channels) != 4 or len(self.stage_blocks) != 4:
            raise ValueError("stage_channels and stage_blocks need 4 entries (strides 4, 8, 16, 32)")

    def to_dict(self) -> dict:
        """Plain, checkpoint-safe dict (lists and numbers only)."""
        return _plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        """Inverse of :meth:`to_dict`; unknown keys are ignored.

        A dict without ``depth_uncertainty`` reads False, without ``keypoint_shift_px`` 0: the rules of the files
        written before those fields.
        """
        return _from_plain(cls, {"depth_uncertainty": False, "keypoint_shift_px": 0.0, **d})


@dataclass(frozen=True)
class InputConfig:
    """How an image becomes the network input.

    The image is resized by ``sx = input_width_px / W`` and ``sy = H' / H`` with ``H'`` the nearest
    multiple of ``size_multiple`` to ``H * sx`` (so 1242x375 -> 640x192, a 0.6 % aspect change that
    ``K`` follows exactly). Training adds a random isotropic scale in ``scale_range``, a random crop
    or pad to ``crop_width_px x crop_height_px`` and a horizontal flip, all with ``K`` updated.

    With probability ``rectify_prob`` a training image first goes through what rectification does to
    a tilted frame: warped to a camera tilted by pitch and roll ~ N(0, ``rectify_sigma_deg``), then
    rectified back (``geomono.rectify``, with the pipeline's border fill ``DETECTOR_BORDER``). The geometry
    is unchanged (the two warps cancel), so the labels are too; the image gains the rectification's filled
    border and two bilinear resamplings, as the pipeline's rectified frames have them.
    """

    input_width_px: int = 640
    size_multiple: int = 32
    crop_width_px: int = 448
    crop_height_px: int = 192
    scale_range: tuple[float, float] = (0.85, 1.15)
    flip_prob: float = 0.5
    rectify_prob: float = 0.0
    rectify_sigma_deg: float = 1.0
    mean_rgb: tuple[float, float, float] = (0.485, 0.456, 0.406)
    std_rgb: tuple[float, float, float] = (0.229, 0.224, 0.225)

    def __post_init__(self) -> None:
        # a weights file carries one: width 0 read as "too tall", an all-zero std gave empty labels, exit 0
        for name in ("input_width_px", "size_multiple", "crop_width_px", "crop_height_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("mean_rgb", "std_rgb"):
            values = tuple(getattr(self, name))
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"{name} must be three finite numbers, got {values}")
        if not all(v > 0 for v in self.std_rgb):
            raise ValueError(f"std_rgb must be positive, got {tuple(self.std_rgb)}")

    def to_dict(self) -> dict:
        """Plain, checkpoint-safe dict."""
        return _plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict) -> InputConfig:
        """Inverse of :meth:`to_dict`; unknown keys are ignored."""
        return _from_plain(cls, d)


@dataclass(frozen=True)
class LossConfig:
    """Loss weights; focal-loss exponents from CenterNet (Zhou et al., 2019, eq. 1: alpha=2, beta=4)."""

    focal_alpha: float = 2.0
    focal_beta: float = 4.0
    weight_heatmap: float = 1.0
    weight_offset: float = 1.0
    weight_depth: float = 1.0
    weight_dims: float = 1.0
    weight_orientation: float = 1.0
    weight_box2d: float = 0.1
    weight_depth_uncertainty: float = 0.1


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation and bookkeeping of a training run."""

    epochs: int = 10
    batch_size: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    seed: int = 0
    workers: int = 0
    val_every_epochs: int = 1
    max_steps: int | None = None
    checkpoint_every_steps: int = 200
    loss: LossConfig = field(default_factory=LossConfig)


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def _tupled(obj):
    if isinstance(obj, list):
        return tuple(_tupled(v) for v in obj)
    return obj


def _from_plain(cls, d: dict):
    names = {f.name for f in fields(cls)}
    return cls(**{k: _tupled(v) for k, v in d.items() if k in names})
