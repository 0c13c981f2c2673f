"""Benchmark: throughput of ``geomono run`` (attitude only) on 1280x720 video.

The clip (``--source``): ``clip`` (default), the Udacity dashcam clip (960x540, ``../shared/data/dashcam``)
upscaled to 1280x720: soft edges, about half the line segments of native 720p footage (the fast path finds a
median 151 segments a frame against 321 on the stills); ``stills``, the 8 native 1280x720 Udacity
advanced-lane-lines stills in turn (the data holds no native 720p video; a still repeats every 8 frames).
Either is re-encoded (H.264) into a temporary folder; every configuration runs the full runner (decode,
estimate, smooth, write ``frames.jsonl``, optionally draw and encode ``overlay.mp4``) on the same
frames, one after the other, in this process. fps = frames / wall time of the run loop; CPU ms/frame =
process CPU time (all threads) per frame, less sensitive to other jobs on a shared machine than wall
time; 1-core CPU fps = 1000 / CPU ms (what one free core sustains; two free cores and the background
threads can reach up to about twice that).

Run: ``nice -n 10 python bench/run_throughput.py [--frames 120] [--match NAME ...]`` (2 shared cores: note the load).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import cv2

from geomono.attitude import AttitudeConfig
from geomono.cli.run import CameraSpec
from geomono.malloc import keep_freed_memory
from geomono.runner import ClassicalEstimator, RunOptions, run_video
from geomono.video import VideoWriter, open_source

CLIP = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dashcam" / "udacity_lanelines_p1"
DATA = Path(os.environ.get("GEOMONO_DATA", CLIP.parents[1]))
CLIP = DATA / "dashcam/udacity_lanelines_p1/test_videos/solidWhiteRight.mp4"
STILLS = DATA / "dashcam/udacity_advanced_lane_lines/test_images"


def make_clip(path: Path, frames: int, source: str = "clip") -> None:
    """``frames`` frames at 1280x720: the dashcam clip upscaled (looping back and forth) or the stills in turn."""
    if source == "stills":
        seq = [cv2.imread(str(p))[:720, :1280] for p in sorted(STILLS.glob("*.jpg"))]
    else:
        src = [f.image for f in open_source(CLIP).frames()]
        seq = [cv2.resize(im, (1280, 720), interpolation=cv2.INTER_LINEAR) for im in src + src[::-1]]
    with VideoWriter(path, fps=25) as w:
        for k in range(frames):
            w.write(seq[k % len(seq)])


def main() -> None:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--match", action="append", default=[], help="run only configurations whose name contains this")
    ap.add_argument("--source", choices=("clip", "stills"), default="clip", help="the video (module docstring)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="geomono_bench_"))
    clip = tmp / "clip720.mp4"
    make_clip(clip, args.frames, args.source)
    camera = CameraSpec(fov_deg=70.0)
    load0 = os.getloadavg()[0]

    t0 = time.perf_counter()
    n = sum(1 for _ in open_source(clip).frames())
    decode_fps = n / (time.perf_counter() - t0)

    configs = [  # (name, estimator config, overlay, background threads[, detect])
        ("lsd, full res, overlay", AttitudeConfig(), True, True),
        ("lsd, full res, overlay, no threads", AttitudeConfig(), True, False),
        ("lsd, full res, no overlay", AttitudeConfig(), False, True),
        ("lsd, full res, 2 bands, overlay", AttitudeConfig(bands=2), True, True),
        ("lsd, full res, 2 bands, no overlay", AttitudeConfig(bands=2), False, True),
        ("lsd, downscale 0.5, overlay", AttitudeConfig(downscale=0.5), True, True),
        ("lsd, downscale 0.5, overlay, no threads", AttitudeConfig(downscale=0.5), True, False),
        ("lsd, downscale 0.5, no overlay", AttitudeConfig(downscale=0.5), False, True),
        ("fld, downscale 0.5, overlay", AttitudeConfig(detector="fld", downscale=0.5), True, True),
        ("fld, downscale 0.5, no overlay", AttitudeConfig(detector="fld", downscale=0.5), False, True),
        ("--fast (fld 0.5 + refine), overlay", AttitudeConfig.fast(), True, True),
        ("--fast (fld 0.5 + refine), no overlay", AttitudeConfig.fast(), False, True),
        ("--detect, lsd full res, overlay", AttitudeConfig(), True, True, True),
        ("--detect --fast, overlay", AttitudeConfig.fast(), True, True, True),
        ("--detect, lsd full res, 2 bands, overlay", AttitudeConfig(bands=2), True, True, True),
    ]
    if args.match:
        configs = [c for c in configs if any(m in c[0] for m in args.match)]
    detector = None
    print(
        f"{n} frames 1280x720 ({args.source}); decode only: {decode_fps:.0f} fps; load average at start {load0:.1f} "
        "(2 cores)"
    )
    print(
        f"| {'configuration':<40} | {'fps':>6} | {'CPU ms/frame':>12} | {'1-core CPU fps':>13} | "
        f"{'estimator ms':>12} | {'valid':>5} |"
    )
    print(f"|{'-' * 42}|{'-' * 8}|{'-' * 14}|{'-' * 15}|{'-' * 14}|{'-' * 7}|")
    for name, cfg, overlay, threads, *detect in configs:
        if detect and detector is None:
            from geomono.cli.run import _load_detector

            detector = _load_detector(None)  # the shipped weights, as 'geomono run --detect'
        out = tmp / name.replace(" ", "_").replace(",", "")
        cpu0 = time.process_time()
        res = run_video(
            clip,
            out,
            camera,
            RunOptions(progress=False, overlay=overlay, plot=False, background_io=threads),
            estimator=ClassicalEstimator(cfg),
            detector=detector if detect else None,
        )
        cpu_ms = 1000 * (time.process_time() - cpu0) / res.summary["frames_processed"]
        s = res.summary
        print(
            f"| {name:<40} | {s['fps']:6.1f} | {cpu_ms:12.1f} | {1000 / cpu_ms:13.1f} | "
            f"{s['estimator_time_ms_mean']:12.1f} | {s['valid_rate']:5.2f} |"
        )
    print(f"load average at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
