"""Inference: weights -> :class:`Detector`; one image + its intrinsics -> typed detections.

The image and ``K`` go through the same resize as validation (:func:`detector.dataset.base_transform`),
so any camera and image size works; a rectify step (``geomono.rectify``) goes before :meth:`Detector.detect`.
"""

from __future__ import annotations

import importlib.resources
import warnings
from pathlib import Path

import numpy as np
import torch

from detector.config import InputConfig, ModelConfig
from detector.dataset import apply_transform, check_input_size, normalize_image
from detector.decode import Decoder, Detection, detections_from_decoded
from detector.model import CenterNet3D, FlipAveraged
from geomono.camera import Intrinsics
from geomono.errors import DetectorError, replaced_whole
from geomono.kitti import KittiObject

DEFAULT_WEIGHTS_NAME = "default.pt"
DEFAULT_SCORE_THRESHOLD = 0.2


def default_weights_path() -> Path:
    """The weights shipped with the package (``detector/weights/default.pt``)."""
    return Path(str(importlib.resources.files("detector") / "weights" / DEFAULT_WEIGHTS_NAME))


def save_weights(
    path: str | Path, model: torch.nn.Module, model_cfg: ModelConfig, input_cfg: InputConfig, **info
) -> None:
    """Save a weights file: the state_dict and the configs (plain types, loadable with ``weights_only=True``)."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    atomic_save(
        {"model": state, "model_cfg": model_cfg.to_dict(), "input_cfg": input_cfg.to_dict(), "info": info}, path
    )


def atomic_save(obj: dict, path: str | Path) -> None:
    """``torch.save`` whole or not at all (:func:`geomono.errors.replaced_whole`): a kill leaves the old file."""
    with replaced_whole(path) as target:
        torch.save(obj, str(target))


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu"):
    """``torch.load(weights_only=True)`` without torch's warnings about a foreign pickle.

    A file that is not a torch checkpoint (a plain pickle of another protocol, say) made torch print a
    two-line ``UserWarning`` before the caller's one-line error; the caller's error is the message.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return torch.load(str(path), map_location=map_location, weights_only=True)


def load_weights(path: str | Path | None = None) -> tuple[CenterNet3D, InputConfig, dict]:
    """Model (eval mode, CPU), input config and info dict from a weights file or a training checkpoint."""
    path = Path(path) if path is not None else default_weights_path()
    if not path.is_file():
        raise DetectorError(f"{path}: weights file not found")
    try:
        ckpt = load_checkpoint(path)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure is a bad weights file
        raise DetectorError(f"{path}: not a weights file ({type(exc).__name__})") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "model_cfg" not in ckpt:
        raise DetectorError(f"{path}: not a geomono detector weights file (no model/model_cfg)")
    try:
        model_cfg = ModelConfig.from_dict(ckpt["model_cfg"])
        input_cfg = InputConfig.from_dict(ckpt.get("input_cfg", {}))
        model = CenterNet3D(model_cfg)
    except Exception as exc:  # noqa: BLE001 - a config the code cannot build is a bad weights file
        raise DetectorError(f"{path}: bad model config in the weights file ({type(exc).__name__}: {exc})") from None
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as exc:
        raise DetectorError(f"{path}: weights do not fit the model ({str(exc).splitlines()[0]})") from None
    bad = [k for k, v in model.state_dict().items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if bad:
        raise DetectorError(
            f"{path}: {len(bad)} of the weights' tensors are not finite (e.g. {bad[0]}): a diverged run"
        )
    model.eval()
    return model, input_cfg, dict(ckpt.get("info", {}))


class Detector:
    """A loaded model and its decoder; ``detect(image, intr)`` -> detections in the image's camera frame.

    ``flip_test`` (default): every head averaged over the image and its mirror image
    (:class:`detector.model.FlipAveraged`), about twice the network's time for a better depth; False runs
    the network once (what ``geomono run`` does on video). ``depth_confidence=False``: detections scored by
    the heatmap peak alone (an ablation).
    """

    def __init__(
        self,
        model: CenterNet3D,
        input_cfg: InputConfig,
        device: str | torch.device = "cpu",
        depth_confidence: bool = True,
        flip_test: bool = True,
    ) -> None:
        model = model.to(device).eval()
        self.model = FlipAveraged(model).eval() if flip_test else model
        self.cfg = model.cfg
        self.input_cfg = input_cfg
        self.decoder = Decoder(model.cfg, depth_confidence).to(device)
        self.device = torch.device(device)

    @classmethod
    def from_weights(
        cls, path: str | Path | None = None, device: str | torch.device = "cpu", flip_test: bool = True
    ) -> Detector:
        """Load :func:`load_weights` (the shipped weights when ``path`` is None)."""
        model, input_cfg, _ = load_weights(path)
        return cls(model, input_cfg, device, flip_test=flip_test)

    @torch.no_grad()
    def detect(
        self,
        image_bgr: np.ndarray,
        intr: Intrinsics,
        t_cam_m: np.ndarray | None = None,
        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
    ) -> list[Detection]:
        """Detect objects in one image.

        Parameters
        ----------
        image_bgr : (H, W, 3) uint8 BGR.
        intr : Intrinsics of this image (its pixels, e.g. after rectification).
        t_cam_m : (3,) float64 or None
            Offset of the image's camera from the label frame (KITTI: ``K^-1 P2[:, 3]``); subtracted
            from the locations. None: zero.
        score_threshold : float
            Keep detections with a heatmap score at least this.
        """
        return self.detect_with_arrays(image_bgr, intr, t_cam_m, score_threshold)[0]

    @torch.no_grad()
    def detect_with_arrays(
        self,
        image_bgr: np.ndarray,
        intr: Intrinsics,
        t_cam_m: np.ndarray | None = None,
        score_threshold: float = DEFAULT_SCORE_THRESHOLD,
    ) -> tuple[list[Detection], dict[str, np.ndarray]]:
        """:meth:`detect`, plus the decoder's arrays for the top-k peaks (network pixels, camera-2 frame)."""
        h, w = image_bgr.shape[:2]
        tf = check_input_size(w, h, self.input_cfg)
        net_img, net_intr = apply_transform(image_bgr, intr, tf)
        x = torch.from_numpy(normalize_image(net_img, self.input_cfg)).unsqueeze(0).to(self.device)
        K = torch.from_numpy(net_intr.K.astype(np.float32)).unsqueeze(0).to(self.device)
        decoded = self.decoder(self.model(x), K)
        arrays = {k: v[0].cpu().numpy() for k, v in decoded.items()}
        t = np.zeros(3) if t_cam_m is None else np.asarray(t_cam_m, np.float64)
        dets = detections_from_decoded(arrays, self.cfg.classes, tf.box_from_net, t, (w, h), score_threshold)
        return dets, arrays


class KittiBoxDetector:
    """A :class:`Detector` as the pipeline's ``(image_bgr, Intrinsics) -> list[KittiObject]``.

    The form that ``geomono.pipeline.detect_frame`` and the video runner take (``geomono.pipeline.Detector``).

    Parameters
    ----------
    detector : the loaded model.
    t_cam_m : (3,) float64 or None, the camera's offset from the label frame (``geomono.kitti.camera_offset_m``).
    score_threshold : keep detections whose heatmap peak is at least this.
    """

    def __init__(
        self, detector: Detector, t_cam_m: np.ndarray | None = None, score_threshold: float = DEFAULT_SCORE_THRESHOLD
    ) -> None:
        self.detector = detector
        self.t_cam_m = t_cam_m
        self.score_threshold = score_threshold

    def __call__(self, image_bgr: np.ndarray, intr: Intrinsics) -> list[KittiObject]:
        """KITTI boxes (with scores) of one image, in its camera frame."""
        dets = self.detector.detect(image_bgr, intr, self.t_cam_m, self.score_threshold)
        return [d.to_kitti() for d in dets]
