"""KITTI object roots (synthetic, real, perturbed) -> network inputs and targets with a consistent ``K``.

A root holds ``image_2/``, ``calib/`` and a label folder (``label_2`` by default, ``label_level`` for
level-frame labels); a list file (one stem a line, like KITTI's ``ImageSets/*.txt``) selects a split.
Every resize, crop and flip updates the intrinsics with the pixels (``Intrinsics.scaled`` /
``cropped``, :func:`geomono.images.resize`), and labels are moved into camera 2's frame by the ``P2``
baseline offset so that ``K`` alone projects them.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from detector.config import InputConfig, ModelConfig
from detector.targets import NetObject, build_targets
from geomono.camera import Intrinsics
from geomono.errors import CalibFormatError, CameraError, InputError, LabelFormatError, first_names
from geomono.images import read_image, resize
from geomono.inputs import list_images
from geomono.kitti import (
    KittiObject,
    calib_image_size,
    camera_offset_m,
    distortion_from_calib,
    key_place,
    projection_key,
    projection_matrix,
    read_calib,
    read_labels,
)
from geomono.rectify import DETECTOR_BORDER, perturb_image, rectify_image
from geomono.rotation import R_cam_level_from_angles


def camera_from_calib(path: str | Path, width: int, height: int) -> tuple[Intrinsics, np.ndarray]:
    """Intrinsics and camera-2 offset from a KITTI calib.

    Returns
    -------
    intr : Intrinsics of ``P2`` (else ``P0``) with the image size.
    t_cam_m : (3,) float64
        ``K^-1 P2[:, 3]``: a label point ``X`` (rectified camera-0 frame) is at ``X + t_cam_m`` in the
        frame whose projection is ``K`` alone (about (0.06, 0, 0) m for KITTI's camera 2).
    """
    calib = read_calib(path)
    size = calib_image_size(path, calib)
    if size is not None and (int(size[0]), int(size[1])) != (width, height):
        # a calib from geomono intrinsics made at another size: P2 is that size's camera, not this image's
        raise CalibFormatError(
            f"{path}: calibrated for {int(size[0])}x{int(size[1])} px, the image is {width}x{height} px (a "
            "training root's calib must be its images' camera)"
        )
    P = projection_matrix(calib, path)
    try:
        return Intrinsics.from_P(P, width, height), camera_offset_m(P)
    except CameraError as exc:  # a P2 of zeros stopped a training with "K[2, 2] is zero", no file named
        raise CalibFormatError(f"{key_place(calib, path, projection_key(calib))}: {exc}") from None


@dataclass(frozen=True)
class InputTransform:
    """The pixel map ``u' = sx u - u0``, ``v' = sy v - v0`` (then a mirror when ``flip``) of one image.

    Attributes
    ----------
    sx, sy : float
        Resize factors.
    u0, v0 : int
        Top-left of the crop in the resized image (negative: padding).
    width, height : int
        Network input size, px.
    flip : bool
        Mirrored about the vertical centre line after the crop: ``u'' = width - 1 - u'``.
    """

    sx: float
    sy: float
    u0: int
    v0: int
    width: int
    height: int
    flip: bool = False

    def box_to_net(self, box: np.ndarray) -> np.ndarray:
        """(4,) or (N, 4) (left, top, right, bottom) original px -> network px."""
        b = np.asarray(box, dtype=np.float64).copy()
        b[..., [0, 2]] = b[..., [0, 2]] * self.sx - self.u0
        b[..., [1, 3]] = b[..., [1, 3]] * self.sy - self.v0
        if self.flip:
            b[..., [0, 2]] = self.width - 1 - b[..., [2, 0]]
        return b

    def clip_box(self, box: np.ndarray) -> np.ndarray:
        """A network-px box cut to the network image ``[0, width - 1] x [0, height - 1]``.

        KITTI's labels are cut to their image, so a box that the random crop cuts is its visible part: the box a
        truncated object has at inference.
        """
        b = np.asarray(box, dtype=np.float64).copy()
        b[..., [0, 2]] = np.clip(b[..., [0, 2]], 0.0, self.width - 1)
        b[..., [1, 3]] = np.clip(b[..., [1, 3]], 0.0, self.height - 1)
        return b

    def box_from_net(self, box: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`box_to_net`."""
        b = np.asarray(box, dtype=np.float64).copy()
        if self.flip:
            b[..., [0, 2]] = self.width - 1 - b[..., [2, 0]]
        b[..., [0, 2]] = (b[..., [0, 2]] + self.u0) / self.sx
        b[..., [1, 3]] = (b[..., [1, 3]] + self.v0) / self.sy
        return b


def base_transform(width: int, height: int, cfg: InputConfig) -> InputTransform:
    """The inference resize: width to ``input_width_px``, height to the nearest multiple of ``size_multiple``."""
    sx = cfg.input_width_px / width
    m = cfg.size_multiple
    out_w = int(round(width * sx / m)) * m
    out_h = max(m, int(round(height * sx / m)) * m)
    return InputTransform(out_w / width, out_h / height, 0, 0, out_w, out_h)


#: The tallest image the detector takes, as a multiple of its width (its input's width is fixed).
MAX_INPUT_ASPECT = 4


def check_input_size(width: int, height: int, cfg: InputConfig) -> InputTransform:
    """The inference transform of a ``width`` x ``height`` image; InputError for one too tall for the detector."""
    tf = base_transform(width, height, cfg)
    if tf.height > MAX_INPUT_ASPECT * tf.width:
        # the width goes to input_width_px: a 3x2000 px image became a 640x426,667 input (12 GB and growing)
        raise InputError(
            f"a {width}x{height} px image is more than {MAX_INPUT_ASPECT} times as tall as wide: the detector's "
            f"input would be {tf.width}x{tf.height} px (it scales the width to {cfg.input_width_px}); crop it"
        )
    return tf


def apply_transform(image: np.ndarray, intr: Intrinsics, tf: InputTransform) -> tuple[np.ndarray, Intrinsics]:
    """Resize, crop/pad (zeros) and flip an image; returns the network image and its intrinsics."""
    img, intr_r = resize(image, intr, tf.sx, tf.sy)
    out = np.zeros((tf.height, tf.width, 3), dtype=np.uint8)
    h, w = img.shape[:2]
    su0, sv0 = max(tf.u0, 0), max(tf.v0, 0)
    su1, sv1 = min(tf.u0 + tf.width, w), min(tf.v0 + tf.height, h)
    if su1 > su0 and sv1 > sv0:
        out[sv0 - tf.v0 : sv1 - tf.v0, su0 - tf.u0 : su1 - tf.u0] = img[sv0:sv1, su0:su1]
    intr_c = intr_r.cropped(tf.u0, tf.v0, tf.width, tf.height)
    if tf.flip:
        out = np.ascontiguousarray(out[:, ::-1])
        intr_c = Intrinsics(intr_c.fx, intr_c.fy, tf.width - 1 - intr_c.cx, intr_c.cy, tf.width, tf.height)
    return out, intr_c


def normalize_image(image_bgr: np.ndarray, cfg: InputConfig) -> np.ndarray:
    """(H, W, 3) uint8 BGR -> (3, H, W) float32 RGB, standardised by ``mean_rgb``/``std_rgb``."""
    rgb = image_bgr[:, :, ::-1].astype(np.float32) / 255.0
    rgb = (rgb - np.asarray(cfg.mean_rgb, np.float32)) / np.asarray(cfg.std_rgb, np.float32)
    return np.ascontiguousarray(rgb.transpose(2, 0, 1))


def flip_object(obj: NetObject) -> NetObject:
    """Mirror an object with the image (``x -> -x``, ``ry -> pi - ry``); the 2D box is mirrored by the caller."""
    loc = obj.location_m.copy()
    loc[0] = -loc[0]
    ry = (math.pi - obj.rotation_y_rad + math.pi) % (2 * math.pi) - math.pi
    return NetObject(obj.class_id, loc, obj.dims_m, ry, obj.box2d_px)


def read_split(root: Path, list_file: str | Path | None) -> list[str]:
    """Frame stems of a root: those in ``list_file`` (one a line), else every image of ``image_2``."""
    if list_file is None:
        return [p.stem for p in list_images(root / "image_2")]
    path = Path(list_file)
    if not path.is_file():
        raise InputError(f"{path}: list file not found")
    names = [line.strip() for line in path.read_text().splitlines() if line.strip()]
    unique = list(dict.fromkeys(names))
    if len(unique) < len(names):  # a repeated frame trained twice an epoch without a word (session 35's QA)
        from collections import Counter

        from geomono.cli.common import warn_once

        repeated = [n for n, k in Counter(names).items() if k > 1]
        warn_once(
            f"repeated-frames:{path}",
            f"{path}: {len(repeated)} frame(s) listed more than once (e.g. {repeated[0]}): each is taken once, as "
            "eval --frames takes them",
        )
    return unique


class KittiDetectionDataset(torch.utils.data.Dataset):
    """One KITTI object root as training or validation samples.

    ``dataset[i]`` is a dict: ``image (3, H, W) float32``, ``K (3, 3) float32`` of that image, the
    :func:`detector.targets.build_targets` arrays as tensors (its ``index`` is the objects' flat heatmap cells),
    and ``index_in_dataset`` (int), the ``i`` of ``dataset[i]``. ``train=True``
    draws a random scale, crop and flip from a generator seeded by ``(seed, epoch, index)``, and the
    tilt-and-rectify round trip of ``InputConfig.rectify_prob`` from one seeded by ``(seed, epoch, index, 1)``.
    """

    def __init__(
        self,
        root: str | Path,
        model_cfg: ModelConfig,
        input_cfg: InputConfig,
        list_file: str | Path | None = None,
        label_dir: str = "label_2",
        train: bool = False,
        seed: int = 0,
    ) -> None:
        self.root = Path(root)
        if not (self.root / "image_2").is_dir():
            raise InputError(f"{self.root}: not a KITTI object root (no image_2/)")
        if not (self.root / label_dir).is_dir():  # without it every frame would be a frame of no objects
            raise InputError(f"{self.root / label_dir}: no such label folder (--label-dir)")
        self.model_cfg, self.input_cfg = model_cfg, input_cfg
        self.label_dir, self.train, self.seed = label_dir, train, seed
        self.epoch = 0
        images = {p.stem: p for p in list_images(self.root / "image_2")}
        self.frames = []
        unlabelled, uncalibrated = [], []
        for stem in read_split(self.root, list_file):
            if stem not in images:
                raise InputError(f"{self.root}: frame {stem} listed but has no image")
            if not (self.root / "calib" / f"{stem}.txt").is_file():
                if list_file is not None:  # asked for by name: a frame that cannot be used is the list's mistake
                    raise InputError(f"{self.root}: frame {stem} listed but has no calib file")
                uncalibrated.append(stem)  # a frame without calibration cannot be a 3D sample
                continue
            if not (self.root / label_dir / f"{stem}.txt").is_file():
                # not a frame without objects (an empty file is one): its cars would be taught as background
                unlabelled.append(stem)
                continue
            self._check_labels(self.root / label_dir / f"{stem}.txt")
            if distortion_from_calib(self.root / "calib" / f"{stem}.txt") is not None:
                # trained on its distorted pixels, validated unlike detect (which undistorts), as perturb refuses
                raise InputError(
                    f"{self.root / 'calib' / (stem + '.txt')}: a D: line (lens distortion): the detector trains on "
                    "pinhole images; undistort the frames first and write their calib without it"
                )
            self.frames.append((stem, images[stem]))
        for left_out, folder, what in ((unlabelled, label_dir, "label"), (uncalibrated, "calib", "calib")):
            if left_out:
                shown = first_names(left_out)
                print(
                    f"geomono: warning: {self.root / folder}: no {what} file for {len(left_out)} frame(s), left "
                    f"out: {shown}",
                    file=sys.stderr,
                )
        if not self.frames:
            raise InputError(f"{self.root}: no frame with an image, a calib file and a label file")

    def _check_labels(self, path: Path) -> None:
        """Read a frame's label file before training; a malformed line or a trained object of no size is an error.

        An object of a trained class needs positive dimensions: a zero height made the loss infinite at step 1,
        reported as "training diverged".
        """
        for k, lab in enumerate(read_labels(path), start=1):
            if lab.type in self.model_cfg.classes and not all(d > 0 for d in lab.dimensions):
                h, w, length = lab.dimensions
                raise LabelFormatError(
                    f"{path}: object {k} ({lab.type}) has dimensions h={h:g} w={w:g} l={length:g} m: a trained "
                    "class needs positive sizes"
                )

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        """Change the augmentation draws (call once per epoch)."""
        self.epoch = epoch

    def load(self, i: int) -> tuple[np.ndarray, Intrinsics, np.ndarray, list[KittiObject]]:
        """Raw frame ``i``: BGR image, intrinsics, camera-2 offset (3,) m, labels (all classes)."""
        stem, img_path = self.frames[i]
        image = read_image(img_path)
        h, w = image.shape[:2]
        intr, t_cam = camera_from_calib(self.root / "calib" / f"{stem}.txt", w, h)
        label_path = self.root / self.label_dir / f"{stem}.txt"
        return image, intr, t_cam, read_labels(label_path)

    def check_frames(self, progress: bool = False) -> None:
        """Read every frame as :meth:`load` does and check that the detector takes its image size.

        For a validation root before training: a tall image or a calib of another size there had stopped
        the run at its first validation, an epoch in.
        """
        from tqdm import tqdm

        for i in tqdm(range(len(self)), desc="check val", disable=not progress, file=sys.stderr, leave=False):
            image = self.load(i)[0]
            try:
                check_input_size(image.shape[1], image.shape[0], self.input_cfg)
            except InputError as exc:
                raise InputError(f"{self.frames[i][1]}: {exc}") from None

    def transform_for(self, i: int, width: int, height: int) -> InputTransform:
        """The base transform, plus the seeded random scale/crop/flip when training."""
        base = base_transform(width, height, self.input_cfg)
        if not self.train:
            return base
        cfg = self.input_cfg
        rng = np.random.default_rng([self.seed, self.epoch, i])
        s = rng.uniform(*cfg.scale_range)
        sx, sy = base.sx * s, base.sy * s
        rw, rh = int(round(width * sx)), int(round(height * sy))
        cw, ch = cfg.crop_width_px, cfg.crop_height_px
        u0 = int(rng.integers(min(0, rw - cw), max(0, rw - cw) + 1))
        v0 = int(rng.integers(min(0, rh - ch), max(0, rh - ch) + 1))
        return InputTransform(sx, sy, u0, v0, cw, ch, bool(rng.random() < cfg.flip_prob))

    def rectify_draw(self, i: int) -> np.ndarray | None:
        """``R_cam_level`` of sample ``i``'s tilt-and-rectify round trip (``InputConfig.rectify_prob``), or None."""
        cfg = self.input_cfg
        if not self.train or cfg.rectify_prob <= 0:
            return None
        rng = np.random.default_rng([self.seed, self.epoch, i, 1])  # apart from the crop draws
        if rng.random() >= cfg.rectify_prob:
            return None
        pitch, roll = np.radians(rng.normal(0.0, cfg.rectify_sigma_deg, 2))
        return R_cam_level_from_angles(float(pitch), float(roll))

    def rectify_augment(self, i: int, image: np.ndarray, intr: Intrinsics) -> np.ndarray:
        """Sample ``i``'s image tilted by :meth:`rectify_draw` and rectified back (unchanged if not drawn)."""
        R = self.rectify_draw(i)
        if R is None:
            return image
        return rectify_image(perturb_image(image, intr.K, R).image, intr.K, R, border=DETECTOR_BORDER).image

    def __getitem__(self, i: int) -> dict:
        image, intr, t_cam, labels = self.load(i)
        image = self.rectify_augment(i, image, intr)
        tf = self.transform_for(i, image.shape[1], image.shape[0])
        net_img, net_intr = apply_transform(image, intr, tf)
        classes = self.model_cfg.classes
        objects = []
        for lab in labels:
            if lab.type not in classes:
                continue
            obj = NetObject(
                classes.index(lab.type),
                np.asarray(lab.location, np.float64) + t_cam,
                np.asarray(lab.dimensions, np.float64),
                float(lab.rotation_y),
                tf.clip_box(tf.box_to_net(np.asarray(lab.bbox))),
            )
            objects.append(flip_object(obj) if tf.flip else obj)
        stride = self.model_cfg.stride
        targets = build_targets(objects, net_intr.K, tf.height // stride, tf.width // stride, self.model_cfg)
        out = {k: torch.from_numpy(v) for k, v in targets.items()}
        out["image"] = torch.from_numpy(normalize_image(net_img, self.input_cfg))
        out["K"] = torch.from_numpy(net_intr.K.astype(np.float32))
        out["index_in_dataset"] = i
        return out
