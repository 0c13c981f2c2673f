"""The paper's perturbation table: detection AP on original and perturbed images, with and without rectification.

MonoEF's protocol (Zhou et al., CVPR 2021, sec. 4.2): pitch, roll ~ N(0, sigma) per image. Methods:

  (a) the detector alone, (b) rectified with the true attitude, (c) rectified with the classical estimate,
  (d) rectified with the learned estimate; optionally (c') ``classical-fast``, the classical estimator's fast
  path (``AttitudeConfig.fast()``, ``geomono attitude --fast``),

scored in the level frame against ``label_level`` and in the camera frame against ``label_2``.

    python bench/perturbation.py --data VAL_ROOT [--sigma-deg 1 --seed 0] [--work DIR] [--json FILE]
                                 [--methods none,gt,classical,learned[,classical-fast]] [--weights FILE]
                                 [--score-threshold 0.2] [--ransac-seed 0]
    python bench/perturbation.py --from-json FILE     # the tables of an earlier run's --json again

VAL_ROOT: a KITTI object root with ``label_2`` (a synthetic validation set made with ``--sigma-deg 0`` and an
unseen seed, or the real frames of ``../shared/data/kitti_object/training``). Prints the tables in the paper's
layout (original / disturbed / decrease), Car AP R40 at IoU 0.7 and 0.5, E/M/H, and with row (a) the loss
against the detector alone on the original frames ((a) original minus the row's disturbed).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from geomono.cli.common import attitude_source  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.inputs import expand_inputs  # noqa: E402
from geomono.kitti import calib_camera_offset_m, intrinsics_from_calib, write_labels  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.metrics.kitti_ap import evaluate_folders  # noqa: E402
from geomono.perturb import perturb_root  # noqa: E402
from geomono.pipeline import detect_frame  # noqa: E402

METHOD_NAMES = {
    "none": "(a) detector alone",
    "gt": "(b) true attitude",
    "classical": "(c) classical",
    "classical-fast": "(c') classical fast",
    "learned": "(d) learned",
}


def run_set(
    root: Path, method: str, out: Path, det, threads: int, score_threshold: float = 0.2, ransac_seed: int = 0
) -> dict:
    """Detect every frame of ``root`` with ``method``'s rectification; labels in ``out/cam`` and ``out/level``.

    ``ransac_seed`` is the classical estimator's ``AttitudeConfig.seed`` (both of its paths).
    """
    from detector.infer import KittiBoxDetector
    from geomono.attitude import AttitudeConfig

    if method == "gt" and not (root / "attitude.csv").is_file():
        # A real KITTI root: its own attitude is unknown; KITTI's camera is level to within its mounting.
        method = "none"
    if method == "classical-fast":
        # detect --attitude classical --fast
        source = attitude_source("classical", [root], AttitudeConfig.fast(seed=ransac_seed))
    elif method == "classical":
        source = attitude_source("classical", [root], AttitudeConfig(seed=ransac_seed))
    else:
        source = attitude_source(method, [root])
    for sub in ("cam", "level"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
        (out / sub).mkdir(parents=True)
    times = {"attitude_ms": [], "detect_ms": [], "rectify_ms": []}
    invalid = 0
    for fr in expand_inputs([root]):
        if fr.calib_path is None:
            continue
        image = read_image(fr.image_path)
        h, w = image.shape[:2]
        intr = intrinsics_from_calib(fr.calib_path, w, h)
        t_cam = calib_camera_offset_m(fr.calib_path)
        detector = KittiBoxDetector(det, t_cam, score_threshold)

        t0 = time.perf_counter()
        att = source(fr.frame, image, intr)
        att_ms = (time.perf_counter() - t0) * 1e3
        invalid += att is not None and not att.valid
        res = detect_frame(image, intr, detector, att, t_cam_m=t_cam)
        times["attitude_ms"].append(att_ms)
        times["detect_ms"].append(res.time_ms["detect_ms"])
        times["rectify_ms"].append(res.time_ms["rectify_ms"])
        write_labels(out / "cam" / f"{fr.frame}.txt", res.objects_cam)
        write_labels(out / "level" / f"{fr.frame}.txt", res.objects_level)
    return {k: float(np.median(v)) for k, v in times.items()} | {"invalid_attitude": invalid}


#: WORK's record of the run that wrote its detections.
RUN_RECORD = "run.json"


def check_perturbed(data: Path, perturbed: Path, sigma_deg: float, seed: int) -> None:
    """Refuse a ``--perturbed`` folder that ``geomono perturb`` did not make from ``data``, ``sigma_deg``, ``seed``.

    The tables' header names the command line's sigma and seed as the disturbed set's.
    """
    report = perturbed / "perturb.json"
    if not report.is_file():
        raise SystemExit(f"{perturbed}: no perturb.json (not a 'geomono perturb' output)")
    made = json.loads(report.read_text())
    problems = []
    source = Path(made.get("data", ""))
    if source.is_absolute() and source.resolve() != data.resolve():  # (a relative one: perturb's own cwd)
        problems.append(f"made from {made.get('data')}, not {data}")
    if not math.isclose(made.get("sigma_deg", math.nan), sigma_deg, rel_tol=1e-9) or made.get("seed") != seed:
        problems.append(f"sigma {made.get('sigma_deg')} deg and seed {made.get('seed')}, not {sigma_deg} and {seed}")
    if problems:
        raise SystemExit(f"{perturbed}: " + "; ".join(problems))


def score(gt_dir: Path, det_dir: Path) -> dict:
    """Car rows of the evaluation: {"0.7": {"3d": [E, M, H], "bev": ..., "2d": ...}, "0.5": ...} (R40)."""
    result = evaluate_folders(gt_dir, det_dir, ("Car",)).result
    out = {}
    for key, name in (("Car", "0.7"), ("Car@0.5", "0.5")):
        row = result[key]
        out[name] = {m: list(row.metric(m).R40) for m in ("3d", "bev", "2d")}
    return out


def print_table(results: dict, methods: list[str], frame: str, iou: str, metric: str) -> None:
    """One table in the paper's layout: rows = methods, columns = original / disturbed / decrease (E/M/H)."""
    title = f"Car AP{metric.upper()} R40 @ IoU {iou}, scored in the {frame} frame"
    # The paper's decrease is each method's own original minus its disturbed. A method can also change its
    # original (the classical estimate of a level frame is not exactly level), so with row (a) present the last
    # column is the loss against the detector alone on the original frames: (a) original minus disturbed.
    ref = results["none"]["original"][frame][iou][metric] if "none" in results else None
    print(f"\n{title}")
    extra = f"{'vs (a) original E/M/H':^24}" if ref is not None else ""
    print(f"{'method':<22}{'original E/M/H':^24}{'disturbed E/M/H':^24}{'decrease E/M/H':^24}{extra}")

    def fmt(v):
        return " ".join(f"{x:6.2f}" for x in v)

    for m in methods:
        o = results[m]["original"][frame][iou][metric]
        d = results[m]["disturbed"][frame][iou][metric]
        dec = [a - b for a, b in zip(o, d)]
        row = f"{METHOD_NAMES[m]:<22}{fmt(o):^24}{fmt(d):^24}{fmt(dec):^24}"
        if ref is not None:
            row += f"{fmt([a - b for a, b in zip(ref, d)]):^24}"
        print(row)


def print_all(results: dict, methods: list[str]) -> None:
    """Every table (level and camera frame, IoU 0.7 and 0.5, 3D / BEV / 2D; 2D once) and the times per frame."""
    for frame in ("level", "cam"):
        for iou in ("0.7", "0.5"):
            for metric in ("3d", "bev", "2d"):
                if metric == "2d" and iou == "0.5":
                    continue  # the devkit's Car@0.5 row keeps the 2D overlap at 0.7: the 0.7 table again
                print_table(results, methods, frame, iou, metric)
    print("\nmedian ms per frame (disturbed set): attitude / rectify / detect")
    for m in methods:
        t = results[m]["disturbed"].get("time")
        if t is None:
            print(f"{METHOD_NAMES[m]:<22}   (not recorded)")
            continue
        print(
            f"{METHOD_NAMES[m]:<22}{t['attitude_ms']:8.1f}{t['rectify_ms']:8.1f}{t['detect_ms']:8.1f}"
            f"   invalid attitudes: {t['invalid_attitude']}"
        )


def main(argv=None) -> int:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, help="KITTI object root with label_2 (the original images); required")
    p.add_argument("--perturbed", type=Path, help="an existing 'geomono perturb' output of --data (else made)")
    p.add_argument("--sigma-deg", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--methods", default="none,gt,classical,learned")
    p.add_argument("--work", type=Path, default=Path("/tmp/geomono-perturbation"))
    p.add_argument("--weights", type=Path, help="detector weights (default: shipped)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument(
        "--score-threshold",
        type=float,
        default=0.2,
        help="keep detections whose heatmap peak is at least this (default 0.2, 'geomono detect''s default; "
        "bench/detector_accuracy.py scores at 0.05)",
    )
    p.add_argument(
        "--ransac-seed", type=int, default=0, help="the classical estimator's RANSAC seed (AttitudeConfig.seed)"
    )
    p.add_argument("--no-flip-test", action="store_true", help="one network pass per image (no mirror averaging)")
    p.add_argument("--json", type=Path)
    p.add_argument("--from-json", type=Path, help="print the tables of an earlier run's --json (no detection)")
    args = p.parse_args(argv)
    if args.from_json is not None:
        results = json.loads(args.from_json.read_text())
        print(f"tables of {args.from_json}")
        print_all(results, list(results))
        return 0
    if args.data is None:
        p.error("--data is required (or --from-json)")

    import torch

    from detector.infer import Detector

    torch.set_num_threads(args.threads)
    det = Detector.from_weights(args.weights, flip_test=not args.no_flip_test)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    perturbed = args.perturbed
    if perturbed is None:
        perturbed = args.work / "perturbed"
        perturb_root(args.data, perturbed, math.radians(args.sigma_deg), args.seed, overwrite=True)
    else:
        check_perturbed(args.data, perturbed, args.sigma_deg, args.seed)
    sets = {"original": args.data, "disturbed": perturbed}
    # what made WORK's detections (bench/perturbation_bootstrap.py reads them and checks this)
    args.work.mkdir(parents=True, exist_ok=True)
    record = {
        "data": str(args.data.resolve()),
        "perturbed": str(perturbed.resolve()),
        "sigma_deg": args.sigma_deg,
        "seed": args.seed,
        "weights": str(args.weights) if args.weights else "shipped",
        "flip_test": not args.no_flip_test,
        "score_threshold": args.score_threshold,
        "ransac_seed": args.ransac_seed,
        "methods_done": [],
    }
    earlier = args.work / RUN_RECORD
    if earlier.is_file():  # an earlier run's methods stand where it ran as this one does
        kept = json.loads(earlier.read_text())
        if {k: v for k, v in kept.items() if k != "methods_done"} == {
            k: v for k, v in record.items() if k != "methods_done"
        }:
            record["methods_done"] = [m for m in kept.get("methods_done", []) if m not in methods]
    (args.work / RUN_RECORD).write_text(json.dumps(record, indent=2))
    results: dict = {}
    for m in methods:
        results[m] = {}
        for set_name, root in sets.items():
            out = args.work / set_name / m
            timing = run_set(root, m, out, det, args.threads, args.score_threshold, args.ransac_seed)
            level_gt = root / "label_level" if (root / "label_level").is_dir() else root / "label_2"
            results[m][set_name] = {
                "level": score(level_gt, out / "level"),
                "cam": score(root / "label_2", out / "cam"),
                "time": timing,
            }
            print(f"{m:>10} {set_name:>9}: {timing}", file=sys.stderr)
        record["methods_done"].append(m)
        (args.work / RUN_RECORD).write_text(json.dumps(record, indent=2))
    print(
        f"data: {args.data}  perturbed: {perturbed} (sigma {args.sigma_deg} deg, seed {args.seed}); "
        f"score threshold {args.score_threshold}; RANSAC seed {args.ransac_seed}"
    )
    print_all(results, methods)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
