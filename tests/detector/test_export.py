"""The ONNX graph (network + decoder, K as an input) gives what torch gives."""

import numpy as np
import torch

from detector.decode import DECODED_NAMES
from detector.export import ExportModule, check_onnx, export_onnx, run_onnx
from detector.model import CenterNet3D


def test_onnxruntime_matches_torch_for_any_K_and_size(tmp_path):
    torch.manual_seed(0)
    model = CenterNet3D().eval()
    path = export_onnx(model, tmp_path / "det.onnx")
    assert check_onnx(model, path) < 1e-3
    g = torch.Generator().manual_seed(1)
    for h, w, f in [(192, 640, 371.0), (128, 256, 900.0)]:
        image = torch.randn(1, 3, h, w, generator=g)
        K = torch.tensor([[[f, 0.0, w / 2 + 7], [0.0, f * 0.99, h / 2 - 5], [0.0, 0.0, 1.0]]])
        with torch.no_grad():
            ref = dict(zip(DECODED_NAMES, ExportModule(model)(image, K)))
        got = run_onnx(path, image.numpy(), K.numpy())
        assert np.array_equal(got["class_id"], ref["class_id"].numpy())
        for name in ("score", "location_m", "dims_m", "rotation_y_rad", "box2d_px"):
            assert np.allclose(got[name], ref[name].numpy(), atol=1e-3, rtol=1e-4), name


def test_K_is_an_input_not_a_constant(tmp_path):
    torch.manual_seed(0)
    path = export_onnx(CenterNet3D().eval(), tmp_path / "det.onnx")
    image = np.random.default_rng(0).normal(size=(1, 3, 192, 640)).astype(np.float32)
    K1 = np.array([[[360.0, 0, 320], [0, 360, 96], [0, 0, 1]]], np.float32)
    K2 = K1.copy()
    K2[0, 0, 0] = K2[0, 1, 1] = 720.0
    z1 = run_onnx(path, image, K1)["location_m"][..., 2]
    z2 = run_onnx(path, image, K2)["location_m"][..., 2]
    assert np.allclose(z2, 2 * z1, rtol=1e-5)  # focal-normalised depth: twice the focal length, twice as far


def test_export_with_and_without_mirror_averaging(tmp_path):
    torch.manual_seed(0)
    model = CenterNet3D().eval()
    once = export_onnx(model, tmp_path / "once.onnx", flip_test=False)
    assert check_onnx(model, once, flip_test=False) < 1e-3
    assert check_onnx(model, once, flip_test=True) > 1e-3  # the averaged graph gives other outputs
