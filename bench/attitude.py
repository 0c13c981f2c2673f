"""Benchmark: the classical attitude estimator side by side with lu-vp-detect (Lu et al., WACV 2017).

Tables
1. YUD training split (51 images): horizon error AUC on [0, 0.25], median |pitch| and |roll| error.
2. KITTI frames of ../shared/data (those with a calib), each warped by ``perturb_image`` with pitch,
   roll ~ N(0, 1 degree), 10 seeded draws a frame: error of the rotation recovered as
   "estimate on the warped frame minus estimate on the original" (median, p90; pitch, roll).
3. Time per KITTI frame (median and minimum), one process, after warm-up, native resolution.
4. Time per 1280x720 dashcam still (geomono only), the frame size of ``geomono run``'s video case.

geomono runs twice: its default (accurate) path, LSD at native resolution, and
``AttitudeConfig.fast()`` (FLD at half resolution + full-resolution refinement of every segment).
``--detector`` / ``--downscale`` override both (and then they differ only in ``refine``), and so do
``--ransac-iterations`` / ``--ransac-preview`` / ``--ransac-restarts``.

Both methods get the same K. The peer's three vanishing directions are turned into pitch and roll by
the same rule as ours (the direction closest to the image's y axis is the vertical; the horizon is
``K^-T d_vertical``). The peer calls OpenCV's LSD and expects OpenCV 4's ``(N, 1, 4)`` output; on
OpenCV 5 its detector is wrapped here (never in the package) to reshape the output.

Usage: ``python bench/attitude.py [--data ../shared/data] [--draws 10] [--json FILE]``
Install the peer with ``pip install --no-deps lu-vp-detect``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from geomono import yud  # noqa: E402
from geomono.attitude import AttitudeConfig, estimate_attitude  # noqa: E402
from geomono.images import read_image  # noqa: E402
from geomono.kitti import intrinsics_from_calib  # noqa: E402
from geomono.malloc import keep_freed_memory
from geomono.metrics.attitude import (  # noqa: E402
    angle_diff_rad,
    horizon_auc,
    horizon_auc_trapezoid,
    horizon_error,
    recovered_perturbation_error,
)
from geomono.rectify import perturb_image  # noqa: E402
from geomono.rotation import R_cam_level_from_angles, angles_from_horizon, horizon_from_angles  # noqa: E402


# ---------------------------------------------------------------------------------------------- peer
class _LsdShape4:
    """Wraps OpenCV 5's LSD so that ``detect`` returns OpenCV 4's ``(N, 1, 4)`` array.

    ``mask_fill``: also drop the segments that border a zero fill (a warp's black border), as geomono's
    ``AttitudeConfig.mask_fill`` does for its own (:func:`geomono.segments.fill_side_mask`).
    """

    def __init__(self, inner, mask_fill: bool = False):
        self._inner = inner
        self.mask_fill = mask_fill

    def detect(self, image):
        out = list(self._inner.detect(image))
        lines = out[0]
        lines = np.zeros((0, 1, 4), np.float32) if lines is None else np.asarray(lines).reshape(-1, 1, 4)
        if self.mask_fill and len(lines):
            from geomono.segments import fill_side_mask

            lines = lines[~fill_side_mask(image, lines.reshape(-1, 4).astype(np.float64))]
        out[0] = lines
        return tuple(out)


class _Cv2Shim:
    """The cv2 module as the peer sees it: everything as is, except the LSD factory."""

    def __init__(self, cv2, mask_fill: bool = False):
        self._cv2 = cv2
        self.mask_fill = mask_fill

    def __getattr__(self, name):
        return getattr(self._cv2, name)

    def createLineSegmentDetector(self, *args, **kwargs):  # noqa: N802 (OpenCV's name)
        return _LsdShape4(self._cv2.createLineSegmentDetector(*args, **kwargs), self.mask_fill)


def peer_module(mask_fill: bool = False):
    """``lu_vp_detect.vp_detection`` with its cv2 replaced by the shim (OpenCV 5's LSD shape; ``mask_fill``)."""
    import cv2
    from lu_vp_detect import vp_detection

    current = vp_detection.cv2
    if int(cv2.__version__.split(".")[0]) >= 5 or mask_fill:
        if not isinstance(current, _Cv2Shim) or current.mask_fill != mask_fill:
            vp_detection.cv2 = _Cv2Shim(current._cv2 if isinstance(current, _Cv2Shim) else cv2, mask_fill)
    return vp_detection


class Peer:
    """lu-vp-detect as an attitude estimator: ``(pitch, roll, horizon, time_ms)``."""

    name = "lu-vp-detect"

    def __init__(self, seed: int = 0, mask_fill: bool = False):
        self.mod = peer_module(mask_fill)
        self.seed, self.mask_fill = seed, mask_fill
        if mask_fill:
            self.name = "lu-vp-detect (fill masked)"

    def __call__(self, image, intr):
        """``(pitch, roll, horizon, time_ms)`` of one image; None angles when it fails."""
        self.mod = peer_module(self.mask_fill)  # the module is shared: another Peer may have set its shim
        det = self.mod.VPDetection(
            length_thresh=30, principal_point=(intr.cx, intr.cy), focal_length=intr.fx, seed=self.seed
        )
        t0 = time.perf_counter()
        try:
            vps = np.asarray(det.find_vps(image), dtype=np.float64)  # (3, 3) rows: directions, y down
        except Exception:  # the peer raises on images it cannot handle: count as a failure
            return None, None, None, (time.perf_counter() - t0) * 1000
        ms = (time.perf_counter() - t0) * 1000
        d = vps / np.linalg.norm(vps, axis=1, keepdims=True)
        v = d[int(np.argmax(np.abs(d[:, 1])))]
        v = v if v[1] >= 0 else -v
        line = np.linalg.solve(intr.K.T, v)
        line = line / math.hypot(line[0], line[1])
        p, r = angles_from_horizon(line, intr.K)
        return p, r, line, ms


class Ours:
    """geomono's classical estimator."""

    def __init__(self, config: AttitudeConfig | None = None, name: str = "geomono default"):
        self.config = config or AttitudeConfig()
        self.name = name

    def __call__(self, image, intr):
        """``(pitch, roll, horizon, time_ms)`` of one image; None angles when invalid."""
        a = estimate_attitude(image, intr, self.config)
        if not a.valid:
            return None, None, None, a.time_ms
        return a.pitch_rad, a.roll_rad, horizon_from_angles(a.pitch_rad, a.roll_rad, intr.K), a.time_ms


# ---------------------------------------------------------------------------------------------- runs
def bench_yud(methods, root: Path):
    from tqdm import tqdm

    frames = list(yud.iter_frames(root, "train"))
    out = {m.name: {"err": [], "err_v": [], "dp": [], "dr": []} for m in methods}
    for fr in tqdm(frames, desc="YUD", file=sys.stderr):
        img = read_image(fr.image_path)
        for m in methods:
            p, r, line, _ = m(img, fr.intr)
            o = out[m.name]
            o["err"].append(horizon_error(line, fr.horizon, 640, 480))
            o["err_v"].append(horizon_error(line, fr.horizon_vertical, 640, 480))
            o["dp"].append(math.inf if p is None else abs(math.degrees(angle_diff_rad(p, fr.pitch_rad))))
            o["dr"].append(math.inf if r is None else abs(math.degrees(angle_diff_rad(r, fr.roll_rad))))
    return {
        k: {
            "errors": [float(e) for e in v["err"]],
            "n": len(v["err"]),
            "auc": horizon_auc(v["err"]),
            "auc_vertical_gt": horizon_auc(v["err_v"]),
            "auc_trapezoid": horizon_auc_trapezoid(v["err"]),
            "median_pitch_err_deg": float(np.median(v["dp"])),
            "median_roll_err_deg": float(np.median(v["dr"])),
        }
        for k, v in out.items()
    }


def kitti_frames(root: Path):
    for img_path in sorted((root / "image_2").glob("*.png")):
        calib = root / "calib" / f"{img_path.stem}.txt"
        if calib.is_file():
            img = read_image(img_path)
            yield img_path.stem, img, intrinsics_from_calib(calib, img.shape[1], img.shape[0])


def bench_kitti(methods, root: Path, draws: int, sigma_deg: float, seed: int):
    from tqdm import tqdm

    frames = list(kitti_frames(root))
    errs = {m.name: [] for m in methods}
    times = {m.name: [] for m in methods}
    fails = {m.name: 0 for m in methods}
    for k, (_stem, img, intr) in enumerate(tqdm(frames, desc="KITTI", file=sys.stderr)):
        rng = np.random.default_rng([seed, k])
        perts = np.radians(rng.normal(0.0, sigma_deg, size=(draws, 2)))
        base = {}
        for m in methods:
            p, r, _, ms = m(img, intr)
            base[m.name] = (p, r)
            times[m.name].append(ms)
        for dp, dr in perts:
            warped = perturb_image(img, intr.K, R_cam_level_from_angles(dp, dr)).image
            for m in methods:
                p, r, _, ms = m(warped, intr)
                times[m.name].append(ms)
                b = base[m.name]
                if p is None or b[0] is None:
                    fails[m.name] += 1
                    errs[m.name].append((math.inf, math.inf))
                    continue
                e = recovered_perturbation_error(b, (p, r), (dp, dr))
                errs[m.name].append(tuple(abs(math.degrees(x)) for x in e))
    res = {}
    for name, e in errs.items():
        e = np.array(e)
        res[name] = {
            "errors_deg": e.tolist(),
            "n_frames": len(frames),
            "n_warps": len(e),
            "failures": fails[name],
            "pitch_median_deg": float(np.median(e[:, 0])),
            "pitch_p90_deg": float(np.percentile(e[:, 0], 90)),
            "roll_median_deg": float(np.median(e[:, 1])),
            "roll_p90_deg": float(np.percentile(e[:, 1], 90)),
        }
    return res, times


def _median_min(ts) -> dict:
    return {"median_ms": float(np.median(ts)), "min_ms": float(np.min(ts)), "n": len(ts)}


def bench_time(methods, root: Path, repeats: int = 3):
    """Time per native-resolution KITTI frame after one warm-up pass: median and minimum, ms."""
    frames = list(kitti_frames(root))
    for m in methods:  # warm-up
        m(frames[0][1], frames[0][2])
    res = {}
    for m in methods:
        ts = [m(img, intr)[3] for _ in range(repeats) for _, img, intr in frames]
        res[m.name] = _median_min(ts)
    # The floor under our times: the segment detector alone, on the same frames.
    import cv2

    from geomono.segments import detect_segments

    for m in methods:
        cfg = getattr(m, "config", None)
        if cfg is None:
            continue
        ts = []
        for _ in range(repeats):
            for _, img, _ in frames:
                gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                t0 = time.perf_counter()
                detect_segments(gray, cfg.detector, cfg.downscale, cfg.bands)
                ts.append((time.perf_counter() - t0) * 1000)
        res[f"  of which {cfg.detector} x{cfg.downscale:g}"] = _median_min(ts)
    return res


def bench_stages(config: AttitudeConfig, root: Path, repeats: int = 4) -> dict:
    """Per-stage times of ``estimate_attitude`` on the KITTI frames, ms (median, min).

    The estimator's own ``extra["stage_ms"]`` (grey conversion and segment detection, length and fill
    filtering, refinement when ``config.refine``, lifting through ``K``, the Manhattan fit: RANSAC and
    refinement, then the angles), so the stages are timed exactly as the shipped function runs them.
    """
    frames = list(kitti_frames(root))
    estimate_attitude(frames[0][1], frames[0][2], config)  # warm-up
    times: dict[str, list[float]] = {}
    for _ in range(repeats):
        for _, img, intr in frames:
            a = estimate_attitude(img, intr, config)
            for name, ms in a.extra.get("stage_ms", {}).items():
                times.setdefault(name, []).append(ms)
            times.setdefault("total", []).append(a.time_ms)
    return {k: _median_min(v) for k, v in times.items()}


def dashcam_frames(root: Path):
    """The 1280x720 stills of udacity_advanced_lane_lines with the chessboard intrinsics of data/README.md."""
    from geomono.camera import Intrinsics

    for path in sorted((root / "dashcam" / "udacity_advanced_lane_lines" / "test_images").glob("*.jpg")):
        img = read_image(path)
        h, w = img.shape[:2]
        yield path.stem, img, Intrinsics(1156.0, 1156.0, 671.0, 389.0, w, h)


def bench_time_720p(methods, data: Path, repeats: int = 5):
    """Time per 1280x720 dashcam frame (``geomono run``'s video case), geomono only, after warm-up."""
    frames = list(dashcam_frames(data))
    if not frames:
        return {}
    res = {}
    for m in methods:
        if not isinstance(m, Ours):
            continue
        m(frames[0][1], frames[0][2])
        ts = [m(img, intr)[3] for _ in range(repeats) for _, img, intr in frames]
        res[m.name] = _median_min(ts)
    return res


def plot(yud_res, kitti_res, path: str) -> None:
    """Cumulative error curves: YUD horizon errors, KITTI recovered pitch and roll errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for name, r in yud_res.items():
        e = np.sort(np.asarray(r["errors"]))
        axes[0].step(e, np.arange(1, len(e) + 1) / len(e), where="post", label=f"{name} (AUC {100 * r['auc']:.1f}%)")
    axes[0].set(xlim=(0, 0.25), ylim=(0, 1), xlabel="horizon error / image height", ylabel="fraction of images")
    axes[0].set_title("YUD training split")
    for k, angle in enumerate(("pitch", "roll")):
        ax = axes[k + 1]
        for name, r in kitti_res.items():
            e = np.sort(np.asarray(r["errors_deg"])[:, k])
            ax.step(e, np.arange(1, len(e) + 1) / len(e), where="post", label=name)
        ax.set(xscale="log", xlim=(1e-3, 10), ylim=(0, 1), xlabel=f"recovered {angle} error, deg")
        ax.set_title(f"KITTI warps: {angle}")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def seed_spread(make_methods, args, data: Path, yud_res: dict, kitti_res: dict) -> dict:
    """Table (5): tables (1) and (2) again with other RANSAC seeds (same images and warps); mean, min, max."""
    seeds = [int(s) for s in args.estimator_seeds.split(",") if s.strip()]
    keys = (
        ("YUD AUC %", "yud", "auc", 100.0),
        ("YUD pitch", "yud", "median_pitch_err_deg", 1.0),
        ("YUD roll", "yud", "median_roll_err_deg", 1.0),
        ("KITTI pitch", "kitti", "pitch_median_deg", 1.0),
        ("KITTI roll", "kitti", "roll_median_deg", 1.0),
        ("KITTI pitch p90", "kitti", "pitch_p90_deg", 1.0),
        ("KITTI roll p90", "kitti", "roll_p90_deg", 1.0),
    )

    def row(y: dict, k: dict) -> dict:
        return {m: [scale * (y if src == "yud" else k)[m][key] for _, src, key, scale in keys] for m in y}

    runs = [row(yud_res, kitti_res)]
    for seed in seeds:
        methods = make_methods(seed)
        y = bench_yud(methods, data / "yud")
        k, _ = bench_kitti(methods, data / "kitti_object" / "training", args.draws, args.sigma_deg, args.seed)
        runs.append(row(y, k))
    print(f"\n(5) spread over RANSAC seeds (the main run's, then {', '.join(map(str, seeds))}): mean [min, max]")
    print(f"{'method':<20}" + "".join(f"{name:>24}" for name, *_ in keys))
    out = {}
    for m in runs[0]:
        vals = np.array([r[m] for r in runs])  # (seeds, keys)
        out[m] = {name: vals[:, j].tolist() for j, (name, *_) in enumerate(keys)}
        cells = [f"{v.mean():.3f} [{v.min():.3f}, {v.max():.3f}]" for v in vals.T]
        print(f"{m:<20}" + "".join(f"{c:>24}" for c in cells))
    return out


def main(argv=None) -> int:
    keep_freed_memory()  # as the geomono command line does (geomono.malloc)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--sigma-deg", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the numbers here too")
    ap.add_argument("--plot", help="write a PNG of the error distributions here")
    ap.add_argument("--time-only", action="store_true", help="table (3) only")
    ap.add_argument("--no-peer", action="store_true", help="run geomono only (the peer is slow)")
    ap.add_argument("--no-fast", action="store_true", help="skip geomono's fast path (AttitudeConfig.fast())")
    ap.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads(N) first")
    ap.add_argument("--stages", action="store_true", help="with --time-only: time each stage of the pipeline")
    ap.add_argument("--detector", default=None, help="override AttitudeConfig.detector")
    ap.add_argument("--downscale", type=float, default=None, help="override AttitudeConfig.downscale")
    ap.add_argument("--bands", type=int, default=None, help="override AttitudeConfig.bands")
    ap.add_argument("--ransac-iterations", type=int, default=None, help="override the hypotheses (min = max)")
    ap.add_argument("--ransac-preview", type=int, default=None, help="override AttitudeConfig.ransac_preview (0: off)")
    ap.add_argument("--ransac-restarts", type=int, default=None, help="override AttitudeConfig.ransac_restarts")
    ap.add_argument(
        "--estimator-seeds",
        default="",
        help="comma-separated extra RANSAC seeds (geomono's config seed, the peer's seed): table (5), the spread of "
        "tables (1) and (2) over these seeds and the main run's",
    )
    ap.add_argument(
        "--peer-mask-fill",
        action="store_true",
        help="also drop the peer's segments along a warp's black fill, as geomono drops its own (mask_fill)",
    )
    ap.add_argument(
        "--no-complete-vertical",
        action="store_true",
        help="AttitudeConfig.complete_vertical=False: no search for a vertical when the fitted frame has none",
    )
    args = ap.parse_args(argv)
    data = Path(args.data)
    kw = {}
    if args.detector:
        kw["detector"] = args.detector
    if args.downscale:
        kw["downscale"] = args.downscale
    if args.bands is not None:
        kw["bands"] = args.bands
    if args.ransac_iterations:
        kw["ransac_iterations"] = kw["ransac_min_iterations"] = args.ransac_iterations
    if args.ransac_preview is not None:
        kw["ransac_preview"] = args.ransac_preview or None
    if args.ransac_restarts is not None:
        kw["ransac_restarts"] = args.ransac_restarts
    if args.no_complete_vertical:
        kw["complete_vertical"] = False
    if args.threads is not None:
        import cv2

        cv2.setNumThreads(args.threads)

    def make_methods(seed: int | None) -> list:
        """The methods compared; ``seed`` replaces the estimators' own seeds (None: geomono 0, peer --seed)."""
        skw = kw if seed is None else {**kw, "seed": seed}
        out = [Ours(AttitudeConfig(**skw), "geomono default")]
        if not args.no_fast:
            out.append(Ours(AttitudeConfig.fast(**skw), "geomono fast"))
        if not args.no_peer:
            out.append(Peer(seed=args.seed if seed is None else seed, mask_fill=args.peer_mask_fill))
        return out

    methods = make_methods(None)

    def print_times(time_res, time_720):
        print(f"{'method':<24} {'median':>9} {'min':>9}   (ms per frame)")
        for name, t in time_res.items():
            print(f"{name:<24} {t['median_ms']:>9.1f} {t['min_ms']:>9.1f}")
        if time_720:
            print("\n(4) time per 1280x720 dashcam frame (udacity_advanced_lane_lines stills, after warm-up)")
            for name, t in time_720.items():
                print(
                    f"{name:<24} {t['median_ms']:>9.1f} {t['min_ms']:>9.1f}   ({1000 / t['median_ms']:.0f} fps median)"
                )

    time_res = bench_time(methods, data / "kitti_object" / "training")
    time_720 = bench_time_720p(methods, data)
    if args.time_only:
        print(f"load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
        print("(3) time per KITTI frame (native 1242x375, after warm-up, one process)")
        print_times(time_res, time_720)
        if args.stages:
            for m in methods:
                if isinstance(m, Ours):
                    st = bench_stages(m.config, data / "kitti_object" / "training")
                    print(
                        f"stages of {m.name} (median / min ms): "
                        + ", ".join(f"{k} {v['median_ms']:.1f} / {v['min_ms']:.1f}" for k, v in st.items())
                    )
        return 0
    yud_res = bench_yud(methods, data / "yud")
    kitti_res, _ = bench_kitti(methods, data / "kitti_object" / "training", args.draws, args.sigma_deg, args.seed)

    cpu = platform.processor() or platform.machine()
    print(f"machine: {platform.node()} {cpu}, python {platform.python_version()}")
    print(f"config: {methods[0].config}")
    print("\n(1) YUD training split (51 images)")
    print("    horizon AUC: GT horizon through the horizontal GT vanishing points (the literature's);")
    print("    AUC (vert. GT): GT horizon = vanishing line of the GT vertical, K^-T d_v")
    print("    trapezoid: the horizon AUC integrated as the published evaluation code does (horizon_auc_trapezoid)")
    hdr = f"{'method':<20} {'horizon AUC %':>14} {'AUC (vert. GT) %':>17} {'med pitch err':>14} {'med roll err':>13}"
    print(hdr + f" {'trapezoid %':>12}")
    for name, r in yud_res.items():
        print(
            f"{name:<20} {100 * r['auc']:>14.2f} {100 * r['auc_vertical_gt']:>17.2f} "
            f"{r['median_pitch_err_deg']:>14.3f} {r['median_roll_err_deg']:>13.3f} {100 * r['auc_trapezoid']:>12.2f}"
        )
    n_warps = next(iter(kitti_res.values()))["n_warps"]
    print(f"\n(2) KITTI warps: {n_warps} = frames x {args.draws} draws, pitch, roll ~ N(0, {args.sigma_deg} deg)")
    print(f"{'method':<20} {'pitch med':>10} {'pitch p90':>10} {'roll med':>10} {'roll p90':>10} {'failures':>9}")
    for name, r in kitti_res.items():
        print(
            f"{name:<20} {r['pitch_median_deg']:>10.3f} {r['pitch_p90_deg']:>10.3f} "
            f"{r['roll_median_deg']:>10.3f} {r['roll_p90_deg']:>10.3f} {r['failures']:>9d}"
        )
    print("\n(3) time per KITTI frame (native 1242x375, after warm-up, one process)")
    print_times(time_res, time_720)
    spread = None
    if args.estimator_seeds:
        spread = seed_spread(make_methods, args, data, yud_res, kitti_res)
    print(f"load average at the end {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f}")
    if args.plot:
        plot(yud_res, kitti_res, args.plot)
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "yud": yud_res,
                    "kitti": kitti_res,
                    "time_ms": time_res,
                    "time_720p_ms": time_720,
                    "config": str(methods[0].config),
                    "seed_spread": spread,
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
