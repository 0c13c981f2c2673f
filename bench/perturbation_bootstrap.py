"""How much of the perturbation table's "decrease" is sampling noise: a paired bootstrap over frames.

``bench/perturbation.py`` writes each method's detections on the original and the disturbed set
(``WORK/original/METHOD/{cam,level}``, ``WORK/disturbed/METHOD/{cam,level}``). This script draws the
frames with replacement (seeded), the same draw for the original and the disturbed set, scores both with
``geomono.metrics.kitti_ap.evaluate`` (Car AP3D R40) and reports per method and difficulty the decrease
(original minus disturbed) on the whole set, the bootstrap's 5-95 % interval of it, and the share of draws
in which it is at most ``--target`` (the issue's 1.0 AP point). Paired, because the two sets show the same
scenes: what the draw changes in both at once cancels in their difference.

    python bench/perturbation_bootstrap.py --data VAL_ROOT --perturbed PERTURBED_ROOT --work WORK \
        [--methods gt,classical] [--draws 200] [--seed 0]

R40 AP moves in steps (a max recall that falls across one of the 40 recall points loses that point's
precision, 1.7-2.5 AP points, at once); the bootstrap shows how often such a step is crossed by chance.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from perturbation import RUN_RECORD  # noqa: E402

from geomono.metrics.kitti_ap import evaluate, read_label_folder  # noqa: E402

DIFFICULTIES = ("easy", "moderate", "hard")
ROWS = {"0.7": "Car", "0.5": "Car@0.5"}


def ap3d(gt: dict, det: dict, frames: list[str]) -> dict[str, np.ndarray]:
    """Car AP3D R40 {IoU: (3,) E/M/H} of the frames ``frames`` (repeats allowed: each copy counts)."""
    keys = [f"{i:06d}_{f}" for i, f in enumerate(frames)]
    g = {k: gt[f] for k, f in zip(keys, frames)}
    d = {k: det.get(f, []) for k, f in zip(keys, frames)}
    result = evaluate(g, d, ("Car",))
    return {iou: np.array(result[row].metric("3d").R40, dtype=np.float64) for iou, row in ROWS.items()}


def read_run_record(work: Path, data: Path, perturbed: Path) -> dict:
    """``WORK/run.json`` of the bench/perturbation.py run that wrote the detections, checked against the roots."""
    path = work / RUN_RECORD
    if not path.is_file():
        raise SystemExit(f"{path}: missing (detections of a bench/perturbation.py run from before it recorded them?)")
    record = json.loads(path.read_text())
    for key, root in (("data", data), ("perturbed", perturbed)):
        if Path(record[key]) != root.resolve():
            raise SystemExit(f"{work}: its detections are of {key} {record[key]}, not {root.resolve()}")
    return record


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, type=Path, help="the original KITTI root (label_2, label_level)")
    p.add_argument("--perturbed", required=True, type=Path, help="its 'geomono perturb' output")
    p.add_argument("--work", required=True, type=Path, help="bench/perturbation.py's --work")
    p.add_argument("--methods", default="gt,classical")
    p.add_argument("--frames", default="cam,level", help="scoring frames: cam, level or both")
    p.add_argument("--draws", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target", type=float, default=1.0)
    args = p.parse_args(argv)

    from tqdm import tqdm

    record = read_run_record(args.work, args.data, args.perturbed)
    print(
        f"detections of {args.work}: data {record['data']}, perturbed {record['perturbed']} (sigma "
        f"{record['sigma_deg']} deg, seed {record['seed']}), weights {record['weights']}, flip test "
        f"{record['flip_test']}, score threshold {record['score_threshold']}, RANSAC seed {record['ransac_seed']}"
    )
    missing = [m.strip() for m in args.methods.split(",") if m.strip() and m.strip() not in record["methods_done"]]
    if missing:
        raise SystemExit(f"{args.work}: bench/perturbation.py did not finish {', '.join(missing)} there")
    roots = {"original": args.data, "disturbed": args.perturbed}
    gts = {}
    for name, root in roots.items():
        level = root / "label_level" if (root / "label_level").is_dir() else root / "label_2"
        gts[name] = {
            "cam": read_label_folder(root / "label_2", False),
            "level": read_label_folder(level, False),
        }
    frames = sorted(set(gts["original"]["cam"]) & set(gts["disturbed"]["cam"]))
    rng = np.random.default_rng(args.seed)
    draws = [list(rng.choice(frames, size=len(frames), replace=True)) for _ in range(args.draws)]
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    scoring = [f.strip() for f in args.frames.split(",") if f.strip()]
    print(f"{len(frames)} frames, {args.draws} paired bootstrap draws (seed {args.seed}); Car AP3D R40 decrease")
    header = f"{'method':<16}{'frame':<7}{'IoU':<5}{'difficulty':<10}{'decrease':>9}{'5%':>8}{'95%':>8}"
    print(f"{header}  share <= {args.target}")
    for m in methods:
        for frame in scoring:
            det = {s: read_label_folder(args.work / s / m / frame, True) for s in roots}
            whole = {s: ap3d(gts[s][frame], det[s], frames) for s in roots}
            boot = {iou: [] for iou in ROWS}
            for fr in tqdm(draws, desc=f"{m} {frame}", file=sys.stderr, leave=False):
                o = ap3d(gts["original"][frame], det["original"], fr)
                d = ap3d(gts["disturbed"][frame], det["disturbed"], fr)
                for iou in ROWS:
                    boot[iou].append(o[iou] - d[iou])
            for iou in ROWS:
                dec = whole["original"][iou] - whole["disturbed"][iou]
                b = np.array(boot[iou])
                lo, hi = np.percentile(b, [5, 95], axis=0)
                share = (b <= args.target).mean(axis=0)
                for k, diff in enumerate(DIFFICULTIES):
                    print(f"{m:<16}{frame:<7}{iou:<5}{diff:<10}{dec[k]:9.2f}{lo[k]:8.2f}{hi[k]:8.2f}  {share[k]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
