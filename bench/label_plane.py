"""Absolute attitude on real KITTI frames: the estimators against the plane of the labelled vehicles.

The attitude benchmark (``bench/attitude.py``) scores real KITTI frames by warps, relative to each frame's
own estimate, because KITTI gives no absolute pitch and roll. The 3D labels give one: the vehicles' bottom
centres lie on the road, and the plane through them is the road plane in the camera frame
(``geomono.metrics.attitude.ground_plane_attitude``). This script fits it on every frame of
``kitti_object/training`` and of the ``kitti_tracking`` sequence that has a calib and at least
``--min-objects`` labelled vehicles (Car, Van, Truck), and prints it beside the estimates of geomono's two
classical paths, the learned regressor and the peer lu-vp-detect, all on the unwarped frame.

The plane is the attitude to the ground under the vehicles, the estimators' is mostly the attitude to the
scene's verticals (poles, buildings): on a cambered or cross-sloped road the two differ by the slope, so a
difference here is not all error. The plane's own standard deviation (label noise over few vehicles) is
printed with it.

Run: ``python bench/label_plane.py [--data ../shared/data] [--min-objects 4] [--no-peer] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from attitude import Ours, Peer  # noqa: E402  (the attitude benchmark's wrappers)

from geomono.attitude import AttitudeConfig  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.kitti import intrinsics_from_calib, read_labels  # noqa: E402
from geomono.malloc import keep_freed_memory  # noqa: E402
from geomono.metrics.attitude import angle_diff_rad, ground_plane_attitude  # noqa: E402

VEHICLES = ("Car", "Van", "Truck")


def frames(data: Path):
    """``(name, image path, label path, calib path)`` of the labelled real frames that have a calib."""
    root = data / "kitti_object" / "training"
    for label in sorted((root / "label_2").glob("*.txt")):
        calib = root / "calib" / label.name
        if calib.is_file():
            yield label.stem, root / "image_2" / f"{label.stem}.png", label, calib
    trk = data / "kitti_tracking" / "training"
    for label in sorted((trk / "label_2_per_frame").glob("*.txt")):
        seq, frame = label.stem.split("_")
        calib = trk / "calib" / f"{seq}.txt"
        if calib.is_file():
            yield f"trk{seq}/{frame}", trk / "image_02" / seq / f"{frame}.png", label, calib


class Learned:
    """The learned regressor, as ``(pitch, roll, horizon, time_ms)`` like the benchmark's other wrappers."""

    name = "learned"

    def __init__(self):
        from geomono.cli.common import learned_estimator

        self.est = learned_estimator("bench/label_plane.py")

    def __call__(self, image, intr):
        """``(pitch, roll, None, time_ms)`` of one image; None angles when invalid."""
        a = self.est.estimate(image, intr)
        return (a.pitch_rad, a.roll_rad, None, a.time_ms) if a.valid else (None, None, None, a.time_ms)


def main(argv=None) -> int:
    keep_freed_memory()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(__file__).resolve().parents[2] / "shared" / "data")
    ap.add_argument("--min-objects", type=int, default=4, help="labelled vehicles a frame needs (default 4)")
    ap.add_argument("--no-peer", action="store_true")
    ap.add_argument("--no-learned", action="store_true")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.min_objects < 4:
        ap.error("--min-objects must be at least 4 (a plane and one degree of freedom for its error)")

    methods = [Ours(AttitudeConfig(), "geomono default"), Ours(AttitudeConfig.fast(), "geomono fast")]
    if not args.no_learned:
        methods.append(Learned())
    if not args.no_peer:
        methods.append(Peer())
    rows = []
    for name, image_path, label_path, calib_path in frames(args.data):
        bottoms = [o.location for o in read_labels(label_path) if o.type in VEHICLES]
        if len(bottoms) < args.min_objects:
            continue
        try:
            g = ground_plane_attitude(np.array(bottoms))
        except ValueError:  # the vehicles stand in one line: the plane is not fixed
            continue
        img = read_image(image_path)
        intr = intrinsics_from_calib(calib_path, img.shape[1], img.shape[0])
        est = {}
        for m in methods:
            ep, er, _, _ = m(img, intr)
            est[m.name] = None if ep is None else (ep, er)
        plane = (g.pitch_rad, g.roll_rad, g.pitch_std_rad, g.roll_std_rad, g.rms_m)
        rows.append({"frame": name, "n": len(bottoms), "plane": plane, "estimates": est})
    if not rows:
        print(f"no frame with {args.min_objects} or more labelled vehicles under {args.data}", file=sys.stderr)
        return 1

    deg = math.degrees
    print(f"Frames of {args.data} with >= {args.min_objects} labelled vehicles: pitch / roll, deg")
    head = f"{'frame':<16}{'n':>3}  {'plane of the vehicles':>24}  {'rms m':>5}"
    print(head + "".join(f"  {m.name:>16}" for m in methods))
    for row in rows:
        p, r, ps, rs, rms = row["plane"]
        plane = f"{deg(p):+6.2f}+-{deg(ps):4.2f} {deg(r):+6.2f}+-{deg(rs):4.2f}"
        line = f"{row['frame']:<16}{row['n']:>3}  {plane}  {rms:5.2f}"
        for m in methods:
            e = row["estimates"][m.name]
            line += f"  {'failed':>16}" if e is None else f"  {deg(e[0]):+7.2f} {deg(e[1]):+7.2f} "
        print(line)
    print("\n|estimate - plane|, deg: median pitch / median roll / largest roll, over the frames above")
    summary = {}
    for m in methods:
        d = [
            (abs(deg(angle_diff_rad(e[0], row["plane"][0]))), abs(deg(angle_diff_rad(e[1], row["plane"][1]))))
            for row in rows
            if (e := row["estimates"][m.name]) is not None
        ]
        n_estimated = len(d)
        d = np.array(d) if d else np.full((1, 2), np.nan)
        summary[m.name] = {
            "frames": n_estimated,
            "pitch_median_deg": float(np.median(d[:, 0])),
            "roll_median_deg": float(np.median(d[:, 1])),
            "roll_max_deg": float(np.max(d[:, 1])),
        }
        s = summary[m.name]
        print(f"  {m.name:<16} {s['pitch_median_deg']:6.2f} {s['roll_median_deg']:6.2f} {s['roll_max_deg']:6.2f}")
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "summary": summary}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
