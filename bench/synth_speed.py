"""Speed of ``geomono synth`` at 1242x375 on one core: frames per second, generation and writing.

Usage: ``python bench/synth_speed.py [--frames N] [--seed S]``. OpenCV is limited to one thread;
the table reports process CPU time (what one core spends) and wall time (which includes waiting
for a shared machine) per frame, for independent frames, independent frames written as PNG +
labels, and a ``--sequence`` drive.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geomono.images import png_params  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.synth import SynthConfig, synth_frame, write_frame  # noqa: E402
from geomono.synth.sequence import Drive  # noqa: E402


def _measure(fn, n):
    c0, w0 = time.process_time(), time.perf_counter()
    for i in range(n):
        fn(i)
    return (time.process_time() - c0) / n, (time.perf_counter() - w0) / n


def main() -> None:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = SynthConfig()
    calib = cfg.camera.calib()
    n = args.frames
    synth_frame(cfg, args.seed, 10_000)  # warm-up (imports, caches)
    rows = []
    rows.append(("independent frames, generate", *_measure(lambda i: synth_frame(cfg, args.seed, i), n)))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for sub in ("image_2", "calib", "label_2", "label_level"):
            (out / sub).mkdir()

        def gen_write(i):
            write_frame(out, f"{i:06d}", synth_frame(cfg, args.seed, i), calib)

        rows.append(("independent frames, generate + write", *_measure(gen_write, n)))
        frame = synth_frame(cfg, args.seed, 0)
        rows.append(
            (
                "  PNG encode alone (level 1, as written)",
                *_measure(lambda i: cv2.imencode(".png", frame.image, png_params(1)), n),
            )
        )
        rows.append(
            (
                "  PNG encode, libpng's default filters",
                *_measure(lambda i: cv2.imencode(".png", frame.image, [cv2.IMWRITE_PNG_COMPRESSION, 1]), n),
            )
        )
    drive = Drive(cfg, args.seed)
    it = drive.frames(n + 1)
    next(it)
    rows.append(("--sequence drive, generate", *_measure(lambda i: next(it), n)))
    print(f"geomono synth speed, {cfg.camera.width}x{cfg.camera.height}, {n} frames each, cv2 threads = 1")
    print(f"{'mode':40s} {'cpu ms/frame':>13s} {'wall ms/frame':>14s} {'fps (cpu)':>10s} {'fps (wall)':>11s}")
    for name, cpu, wall in rows:
        print(f"{name:40s} {cpu * 1e3:13.1f} {wall * 1e3:14.1f} {1 / cpu:10.1f} {1 / wall:11.1f}")


if __name__ == "__main__":
    main()
