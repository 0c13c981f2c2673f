"""How much the perturbation table's cells move when level frames are rectified by small, random rotations.

Row (c) of ``bench/perturbation.py`` rectifies each *original* (level) frame by the classical estimator's
small error and rotates the boxes back. This benchmark does the same with errors drawn at random,
``pitch ~ N(0, sigma_pitch)``, ``roll ~ N(0, sigma_roll)`` per frame, over several seeds: the spread of the
camera-frame AP over the seeds is the protocol's own resolution for an estimator of that accuracy, to
compare a row's decrease with.

    python bench/perturbation_jitter.py --data VAL_ROOT [--seeds 0,1,2,3] [--sigma-pitch-deg 0.1]
                                        [--sigma-roll-deg 0.05] [--work DIR] [--json FILE]

VAL_ROOT: a level KITTI object root with ``label_2`` (set 3 of BENCHMARKS.md). Each seed makes a root of
symbolic links to VAL_ROOT's folders with its own ``attitude.csv`` of drawn angles and runs the
perturbation benchmark's row (b) on it (rectify by the given attitude, detect, rotate back); the row
without rectification, (a), is run once. Prints Car AP3D and APBEV R40 at IoU 0.7 and 0.5, E/M/H, scored
in the camera frame against ``label_2``, per seed, then their mean, standard deviation and range.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from perturbation import run_set, score  # noqa: E402

from geomono.kitti import write_attitude_csv  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402

LINKED = ("image_2", "calib", "label_2", "label_level")


def jittered_root(data: Path, out: Path, seed: int, sigma_pitch_rad: float, sigma_roll_rad: float) -> Path:
    """A root of links to ``data``'s folders whose ``attitude.csv`` holds angles drawn with ``seed``."""
    out.mkdir(parents=True, exist_ok=True)
    for name in LINKED:
        link, target = out / name, (data / name).resolve()
        if not target.is_dir():
            continue
        if link.is_symlink() and link.resolve() != target:
            raise SystemExit(f"{link} links to {link.resolve()}, not {target}: choose a new --work")
        if not link.is_symlink():
            link.symlink_to(target, target_is_directory=True)
    frames = sorted(p.stem for p in (data / "image_2").iterdir() if p.is_file())
    rng = np.random.default_rng(seed)
    pitch = rng.normal(0.0, sigma_pitch_rad, len(frames))
    roll = rng.normal(0.0, sigma_roll_rad, len(frames))
    write_attitude_csv(out / "attitude.csv", zip(frames, pitch, roll))
    return out


def cells(metrics: dict) -> list[float]:
    """AP3D @0.7, @0.5, APBEV @0.7, @0.5, each E/M/H, from :func:`perturbation.score`'s result."""
    return [v for m in ("3d", "bev") for iou in ("0.7", "0.5") for v in metrics[iou][m]]


COLUMNS = [f"{m}@{iou} {d}" for m in ("3D", "BEV") for iou in ("0.7", "0.5") for d in "EMH"]


def main(argv=None) -> int:
    keep_freed_memory()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help="a level KITTI object root with label_2")
    p.add_argument("--seeds", default="0,1,2,3")
    p.add_argument("--sigma-pitch-deg", type=float, default=0.1)
    p.add_argument("--sigma-roll-deg", type=float, default=0.05)
    p.add_argument("--work", type=Path, default=Path("/tmp/geomono-perturbation-jitter"))
    p.add_argument("--weights", type=Path, help="detector weights (default: shipped)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--score-threshold", type=float, default=0.2)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)

    import torch

    from detector.infer import Detector

    torch.set_num_threads(args.threads)
    det = Detector.from_weights(args.weights)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    rows: dict[str, list[float]] = {}
    base = run_set(args.data, "none", args.work / "none", det, args.threads, args.score_threshold)
    rows["(a) no rectification"] = cells(score(args.data / "label_2", args.work / "none" / "cam"))
    print(f"(a): {base}", file=sys.stderr)
    for seed in seeds:
        root = jittered_root(
            args.data,
            args.work / f"root_{seed}",
            seed,
            math.radians(args.sigma_pitch_deg),
            math.radians(args.sigma_roll_deg),
        )
        out = args.work / f"seed_{seed}"
        timing = run_set(root, "gt", out, det, args.threads, args.score_threshold)
        rows[f"seed {seed}"] = cells(score(args.data / "label_2", out / "cam"))
        print(f"seed {seed}: {timing}", file=sys.stderr)
    jit = np.array([rows[f"seed {s}"] for s in seeds])
    print(
        f"data: {args.data}; rectified by pitch ~ N(0, {args.sigma_pitch_deg} deg), roll ~ N(0, {args.sigma_roll_deg} "
        f"deg) per frame, seeds {seeds}; Car AP R40 in the camera frame; score threshold {args.score_threshold}"
    )
    width = 24
    print(f"{'':{width}}" + "".join(f"{c:>11}" for c in COLUMNS))
    for name, vals in rows.items():
        print(f"{name:{width}}" + "".join(f"{v:11.2f}" for v in vals))
    print(f"{'mean over seeds':{width}}" + "".join(f"{v:11.2f}" for v in jit.mean(axis=0)))
    print(
        f"{'std over seeds':{width}}" + "".join(f"{v:11.2f}" for v in jit.std(axis=0, ddof=1 if len(seeds) > 1 else 0))
    )
    print(f"{'max - min over seeds':{width}}" + "".join(f"{v:11.2f}" for v in np.ptp(jit, axis=0)))
    if args.json:
        args.json.write_text(json.dumps({"columns": COLUMNS, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
