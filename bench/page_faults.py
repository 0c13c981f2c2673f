"""Benchmark: page faults and time per frame with and without ``geomono.malloc.keep_freed_memory``.

Each measurement runs in a fresh process (the setting is for a whole process), with
``GEOMONO_KEEP_FREED_MEMORY=1`` (on, what the command line does) or ``=0`` (off, glibc's defaults); the two
alternate, ``--pairs`` times per workload. A process loads the KITTI frames of ``../shared/data``, warms up
for 5 frames, then times ``--passes`` frames and counts its minor page faults (``getrusage``) over them.
Workloads: the fast estimator (``AttitudeConfig.fast()``), the shipped detector with the flip test
(``geomono detect``'s default) and with one pass (``geomono run --detect``'s), 2 torch threads.

Run: ``python bench/page_faults.py [--pairs 5] [--passes 45]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

WORKLOADS = ("fast estimator", "detector, flip test", "detector, once")
sys.path.insert(0, str(Path(__file__).resolve().parent))  # bench/attitude.py's frame reader
DATA = Path(os.environ.get("GEOMONO_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def _frames():
    """(image, intrinsics) of the KITTI frames with a calib, as ``bench/attitude.py`` reads them."""
    from attitude import kitti_frames

    root = DATA / "kitti_object" / "training"
    out = [(img, intr) for _, img, intr in kitti_frames(root)]
    if not out:
        raise SystemExit(f"page_faults: no KITTI frames with a calib under {root}")
    return out


def worker(workload: str, passes: int) -> dict:
    """Time ``passes`` frames of one workload in this process; faults and ms per frame."""
    from geomono.malloc import keep_freed_memory

    applied = keep_freed_memory()
    frames = _frames()
    if workload == "fast estimator":
        from geomono.attitude import AttitudeConfig, estimate_attitude

        cfg = AttitudeConfig.fast()

        def step(image, intr):
            estimate_attitude(image, intr, cfg)
    else:
        import torch

        from detector.infer import Detector, load_weights

        torch.set_num_threads(2)
        model, input_cfg, _ = load_weights(None)
        det = Detector(model, input_cfg, flip_test=workload.endswith("flip test"))

        def step(image, intr):
            with torch.no_grad():
                det.detect(image, intr)

    for k in range(5):
        step(*frames[k % len(frames)])
    faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    ts = []
    for k in range(passes):
        t = time.perf_counter()
        step(*frames[k % len(frames)])
        ts.append(time.perf_counter() - t)
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
    maxrss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"applied": applied, "ms": 1000 * float(np.median(ts)), "faults": faults / passes, "maxrss_mb": maxrss_mb}


def _run(workload: str, setting: str, passes: int) -> dict:
    env = dict(os.environ, GEOMONO_KEEP_FREED_MEMORY=setting)
    cmd = [sys.executable, __file__, "--worker", workload, "--passes", str(passes)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=5, help="on/off process pairs per workload")
    ap.add_argument("--passes", type=int, default=45, help="timed frames per process (3 rounds of the 15 frames)")
    ap.add_argument("--worker", choices=WORKLOADS, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.worker, args.passes)))
        return 0
    print(f"load average at start {os.getloadavg()[0]:.2f}; {args.pairs} process pairs per workload, alternating")
    head = f"{'workload':22s} {'setting':7s} {'ms/frame (median of medians)':>29s}"
    print(f"{head} {'faults/frame':>16s} {'max RSS MB':>12s}")
    for workload in WORKLOADS:
        res = {"1": [], "0": []}
        for _ in range(args.pairs):
            for setting in ("0", "1"):
                res[setting].append(_run(workload, setting, args.passes))
        for setting, name in (("1", "on"), ("0", "off")):
            r = res[setting]
            ms = np.median([x["ms"] for x in r])
            faults = [x["faults"] for x in r]
            rss = [x["maxrss_mb"] for x in r]
            print(
                f"{workload:22s} {name:7s} {ms:29.1f} {min(faults):7.0f}-{max(faults):<8.0f}"
                f" {min(rss):5.0f}-{max(rss):<6.0f}"
            )
        faster = sum(on["ms"] < off["ms"] for on, off in zip(res["1"], res["0"]))
        print(f"{'':22s} on faster in {faster} of {args.pairs} pairs; applied: {res['1'][0]['applied']}")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
