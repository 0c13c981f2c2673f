"""Detector speed on the CPU: batch 1, a 1242x375 KITTI image, torch and onnxruntime; parameters and FLOPs.

Usage: python bench/detector_speed.py [--weights FILE] [--threads 2] [--runs 30]
"full" = resize + normalise + network + decode (+ the numpy conversion to detections for torch);
"net+decode" = the graph alone on the 640x192 network input. Medians over --runs after 5 warm-up runs.
Both inference modes: "flip test" (the network averaged over the image and its mirror image, the default of
``geomono detect``) and "once" (one pass, what ``geomono run --detect`` does).
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from detector.dataset import apply_transform, base_transform, normalize_image
from detector.export import ExportModule, export_onnx
from detector.infer import Detector, load_weights
from detector.model import count_macs, count_parameters
from geomono.camera import Intrinsics
from geomono.images import read_image
from geomono.malloc import keep_freed_memory


def _median_ms(fn, runs: int) -> float:
    for _ in range(5):
        fn()
    ts = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def _time_mode(model, input_cfg, flip, image, intr, tf, x, K, session, opts, runs) -> list[tuple[str, float, float]]:
    """(name, full ms, net+decode ms) for torch and onnxruntime in one inference mode."""
    det = Detector(model, input_cfg, flip_test=flip)
    graph = ExportModule(model, flip).eval()
    with torch.no_grad():
        t_full = _median_ms(lambda: det.detect(image, intr), runs)
        t_net = _median_ms(lambda: graph(x, K), runs)
    sess = session(
        str(export_onnx(model, Path(tempfile.mkdtemp()) / "det.onnx", flip_test=flip)),
        opts,
        providers=["CPUExecutionProvider"],
    )

    def ort_full():
        img, kk = apply_transform(image, intr, tf)
        sess.run(None, {"image": normalize_image(img, input_cfg)[None], "K": kk.K.astype(np.float32)[None]})

    o_full = _median_ms(ort_full, runs)
    o_net = _median_ms(lambda: sess.run(None, {"image": x.numpy(), "K": K.numpy()}), runs)
    mode = "flip test" if flip else "once"
    return [(f"torch, {mode}", t_full, t_net), (f"onnxruntime, {mode}", o_full, o_net)]


def main() -> int:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument(
        "--image",
        default=str(
            Path(__file__).resolve().parents[1].parent / "shared/data/kitti_object/training/image_2/000001.png"
        ),
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model, input_cfg, _ = load_weights(args.weights)
    image = read_image(args.image) if Path(args.image).is_file() else np.full((375, 1242, 3), 128, np.uint8)
    if image.shape[:2] != (375, 1242):
        image = np.ascontiguousarray(np.resize(image, (375, 1242, 3)))
    intr = Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
    tf = base_transform(1242, 375, input_cfg)
    net_img, net_intr = apply_transform(image, intr, tf)
    x = torch.from_numpy(normalize_image(net_img, input_cfg))[None]
    K = torch.from_numpy(net_intr.K.astype(np.float32))[None]

    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = args.threads
    opts.inter_op_num_threads = 1
    rows = []
    for flip in (True, False):
        rows += _time_mode(model, input_cfg, flip, image, intr, tf, x, K, ort.InferenceSession, opts, args.runs)
    macs = count_macs(model, tf.height, tf.width)
    print(
        f"input 1242x375 -> network {tf.width}x{tf.height}; {count_parameters(model) / 1e6:.2f} M parameters; "
        f"{macs / 1e9:.2f} GMAC = {2 * macs / 1e9:.2f} GFLOP (convolutions) per network pass (twice that with "
        f"the flip test, the default of geomono detect); {args.threads} threads, batch 1"
    )
    print(f"{'runtime':<24}{'full ms':>9}{'net+decode ms':>15}")
    for name, full, net in rows:
        print(f"{name:<24}{full:9.1f}{net:15.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
