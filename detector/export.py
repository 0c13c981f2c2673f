"""ONNX export: network + decoder in one graph, with the intrinsics ``K`` as an input.

Inputs: ``image (B, 3, H, W)`` float32, normalised as :func:`detector.dataset.normalize_image` does,
``H, W`` multiples of 32 (dynamic); ``K (B, 3, 3)`` float32, the intrinsics of that image. Outputs:
:data:`detector.decode.DECODED_NAMES`, each ``(B, k, ...)`` with ``k = max_objects``, in network pixels
and in the frame whose projection is ``K``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from detector.decode import DECODED_NAMES, Decoder
from detector.model import CenterNet3D, FlipAveraged
from geomono.errors import DetectorError, replaced_whole

ONNX_OPSET = 17


class ExportModule(nn.Module):
    """``(image, K)`` -> the decoded tensors as a tuple in :data:`DECODED_NAMES` order.

    ``flip_test`` (default, as :class:`detector.infer.Detector`): the heads averaged over the image and its
    mirror image inside the graph (:class:`detector.model.FlipAveraged`).
    """

    def __init__(self, model: CenterNet3D, flip_test: bool = True) -> None:
        super().__init__()
        self.model = FlipAveraged(model) if flip_test else model
        self.decoder = Decoder(model.cfg)

    def forward(self, image: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, ...]:  # noqa: D102
        decoded = self.decoder(self.model(image), K)
        return tuple(decoded[name] for name in DECODED_NAMES)


def export_onnx(
    model: CenterNet3D, path: str | Path, height_px: int = 192, width_px: int = 640, flip_test: bool = True
) -> Path:
    """Write the ONNX graph of ``model`` (eval mode) to ``path``; batch, height and width are dynamic.

    Written beside ``path`` and renamed over it, whole or not at all (a size limit left a cut file onnxruntime
    refused as an invalid protobuf); a link or a device (``/dev/null``) is written through.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    module = ExportModule(model.eval(), flip_test).eval()
    image = torch.zeros(1, 3, height_px, width_px)
    K = torch.tensor([[[360.0, 0.0, width_px / 2], [0.0, 360.0, height_px / 2], [0.0, 0.0, 1.0]]])
    dyn = {"image": {0: "batch", 2: "height", 3: "width"}, "K": {0: "batch"}}
    dyn.update({name: {0: "batch"} for name in DECODED_NAMES})
    with warnings.catch_warnings(), replaced_whole(path) as target:
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(
                module,
                (image, K),
                str(target),
                input_names=["image", "K"],
                output_names=list(DECODED_NAMES),
                dynamic_axes=dyn,
                opset_version=ONNX_OPSET,
                dynamo=False,
            )
        except OSError:  # a full disk, a size limit: the user's environment, named by replaced_whole
            raise
        except Exception as exc:  # noqa: BLE001 - report any exporter failure as one line
            raise DetectorError(f"ONNX export failed: {type(exc).__name__}: {str(exc).splitlines()[0]}") from None
    return path


def run_onnx(path: str | Path, image: np.ndarray, K: np.ndarray, threads: int = 2) -> dict[str, np.ndarray]:
    """Run an exported graph with onnxruntime on ``image (B, 3, H, W)`` and ``K (B, 3, 3)`` float32."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    try:
        sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime's errors have no common base: one line
        raise DetectorError(f"{path}: onnxruntime cannot load it ({str(exc).splitlines()[0]})") from None
    outs = sess.run(None, {"image": image.astype(np.float32), "K": K.astype(np.float32)})
    return dict(zip(DECODED_NAMES, outs))


def check_onnx(model: CenterNet3D, path: str | Path, seed: int = 0, flip_test: bool = True) -> float:
    """Largest absolute difference between onnxruntime and torch on a seeded random input (640x192, KITTI-like K).

    Every output is compared; the class indices must match exactly, else the result is infinity.
    ``flip_test`` must be what the graph was exported with.
    """
    g = torch.Generator().manual_seed(seed)
    image = torch.randn(1, 3, 192, 640, generator=g)
    K = torch.tensor([[[371.0, 0.0, 313.0], [0.0, 368.0, 88.0], [0.0, 0.0, 1.0]]])
    with torch.no_grad():
        ref = ExportModule(model.eval(), flip_test)(image, K)
    got = run_onnx(path, image.numpy(), K.numpy())
    worst = 0.0
    for name, r in zip(DECODED_NAMES, ref):
        r = r.numpy()
        if name == "class_id":
            if not np.array_equal(r, got[name]):
                return float("inf")
            continue
        worst = max(worst, float(np.max(np.abs(r - got[name]))))
    return worst
