"""Training of the learned attitude regressor on perturbation-augmented real frames.

Each sample is a real frame warped by a random, known rotation about the optical centre
(``geomono.rectify``'s ``K @ R_cam_level @ inv(K)``, composed with the change to the canonical
intrinsics into one warp), so its label is exact up to the frame's own attitude. KITTI cameras are
level to within their small mounting offset and the road's unevenness (``CONVENTIONS.md``), so a
real KITTI frame's base attitude is taken as level and the label is the applied rotation: the
network learns the *difference* structure, and its targets on held-out warped frames are the
applied rotations. Frames of a root with an ``attitude.csv`` (``geomono synth``, ``--extra-root``) use
that file as their base instead; each sample then comes from the real frames with probability
``--real-fraction`` and from those roots otherwise. With ``--pair-weight`` a real frame comes twice in a
batch, under two rotations, and the loss also scores the difference of the two predictions against the
difference of the two labels, which the frame's own attitude does not bias (:func:`loss_fn`). ``--dashcam``
adds the dashcam stills with known intrinsics to the real frames (:func:`load_dashcam_frames`), and ``--cutout P``
erases a random rectangle of a sample's view with probability P (:func:`cutout`); both are off by default.

Run (background, niced, checkpoints every ``--eval-every`` steps; ``--resume`` continues). The shipped weights'
command (``detector/weights/ATTITUDE.md``, with the two synthetic roots it names)::

    mkdir -p /tmp/att && nohup nice -n 5 python -m detector.attitude_train --steps 10000 \
        --extra-root SYNTH_1 --extra-root SYNTH_2 --orientation --seed 0 --out /tmp/att/attitude_net.pt \
        > /tmp/att/train.log 2>&1 &
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from detector.attitude_net import (
    AttitudeNet,
    AttitudeNetConfig,
    canonical_view,
    g_torch,
    laplace_nll_deg,
    prefilter,
    save_checkpoint,
    targets_from_angles,
    to_gray_float,
)
from detector.infer import atomic_save
from geomono.errors import InputError, write_file_atomic
from geomono.images import read_image
from geomono.kitti import intrinsics_from_calib, read_attitude_csv
from geomono.rotation import H_cam_level, R_cam_level_from_angles, angles_from_R_cam_level

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO_ROOT.parent / "shared" / "data"

#: KITTI object frames held out for validation (000015 has no calib and is not used at all).
VAL_KITTI_FRAMES = ("000012", "000013", "000014")

_FLIP = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class TrainFrame:
    """One base image, prefiltered to about twice the canonical focal length.

    Attributes
    ----------
    name : str
    image : (H, W) float32 grey, 0..1.
    K : (3, 3) float64 intrinsics of ``image``.
    R_cam_level : (3, 3) float64, the base attitude of the frame (identity for a KITTI frame).
    """

    name: str
    image: np.ndarray
    K: np.ndarray
    R_cam_level: np.ndarray

    def flipped(self) -> TrainFrame:
        """The mirror image: ``u -> W - 1 - u``, so ``cx -> W - 1 - cx``; roll and yaw change sign."""
        w = self.image.shape[1]
        K = self.K.copy()
        K[0, 2] = (w - 1) - K[0, 2]
        return TrainFrame(
            self.name + "_flip", np.ascontiguousarray(self.image[:, ::-1]), K, _FLIP @ self.R_cam_level @ _FLIP
        )


def _frame(
    name: str,
    image_path: Path,
    calib_path: Path | None,
    K: np.ndarray | None,
    cfg: AttitudeNetConfig,
    R: np.ndarray | None = None,
) -> TrainFrame:
    img = read_image(image_path)
    if K is None:
        K = intrinsics_from_calib(calib_path, img.shape[1], img.shape[0]).K
    small, K_small = prefilter(img, K, cfg)
    return TrainFrame(name, to_gray_float(small), K_small, np.eye(3) if R is None else R)


def load_real_frames(data_root: Path, cfg: AttitudeNetConfig) -> tuple[list[TrainFrame], list[TrainFrame]]:
    """The real KITTI-camera frames of ``../shared/data``: (train, validation).

    Train: kitti_object 000000-000011, kitti_tracking 0001 frames 10/15/20, kitti_odometry 06 (colour
    and grey). Validation: kitti_object :data:`VAL_KITTI_FRAMES`. All are taken as level.
    """
    obj = data_root / "kitti_object" / "training"
    if not (obj / "image_2").is_dir():
        raise InputError(f"{obj}: KITTI object frames not found")
    train, val = [], []
    for img in sorted((obj / "image_2").glob("*.png")):
        calib = obj / "calib" / f"{img.stem}.txt"
        if not calib.is_file():
            continue
        (val if img.stem in VAL_KITTI_FRAMES else train).append(_frame(f"obj_{img.stem}", img, calib, None, cfg))
    trk = data_root / "kitti_tracking" / "training"
    for img in sorted((trk / "image_02" / "0001").glob("*.png")):
        train.append(_frame(f"trk_0001_{img.stem}", img, trk / "calib" / "0001.txt", None, cfg))
    odo = data_root / "kitti_odometry" / "sequences" / "06"
    if (odo / "intrinsics_derived.txt").is_file():
        vals = {}
        for line in (odo / "intrinsics_derived.txt").read_text().splitlines():
            parts = line.split()
            if len(parts) == 2 and parts[0] in ("fx", "fy", "cx", "cy"):
                vals[parts[0]] = float(parts[1])
        K = np.array([[vals["fx"], 0, vals["cx"]], [0, vals["fy"], vals["cy"]], [0, 0, 1.0]])
        for sub in ("image_2", "image_0"):
            for img in sorted((odo / sub).glob("*.png")):
                train.append(_frame(f"odo_06_{sub}_{img.stem}", img, None, K, cfg))
    return train, val


#: The Udacity advanced-lane-lines stills' camera (1280x720): the chessboard fit of ``../shared/data/README.md``.
DASHCAM_K = np.array([[1156.0, 0.0, 671.0], [0.0, 1156.0, 389.0], [0.0, 0.0, 1.0]])


def load_dashcam_frames(data_root: Path, cfg: AttitudeNetConfig) -> list[TrainFrame]:
    """The 8 dashcam stills with known intrinsics (``dashcam/udacity_advanced_lane_lines/test_images``), taken as level.

    Another camera, another car and other roads than KITTI's (``--dashcam``). Their own attitude is not known:
    like a KITTI frame, each is taken as level, so only the applied rotations are exact labels.
    """
    folder = data_root / "dashcam" / "udacity_advanced_lane_lines" / "test_images"
    paths = sorted(folder.glob("*.jpg"))
    if not paths:
        raise InputError(f"{folder}: no dashcam stills found (--dashcam)")
    return [_frame(f"dashcam_{p.stem}", p, None, DASHCAM_K, cfg) for p in paths]


def load_root_frames(root: Path, cfg: AttitudeNetConfig, limit: int | None = None) -> list[TrainFrame]:
    """Frames of a KITTI root with ``attitude.csv`` (``geomono synth`` / ``perturb`` output) as bases."""
    att = {f: R_cam_level_from_angles(p, r) for f, (p, r) in read_attitude_csv(root / "attitude.csv").items()}
    frames = []
    for img in sorted((root / "image_2").iterdir())[:limit]:
        if img.stem in att and (root / "calib" / f"{img.stem}.txt").is_file():
            frames.append(
                _frame(f"{root.name}_{img.stem}", img, root / "calib" / f"{img.stem}.txt", None, cfg, att[img.stem])
            )
    return frames


# ---------------------------------------------------------------------------------------- samples
def sample_rotation(rng: np.random.Generator, sigma_deg: float, max_deg: float, yaw_max_deg: float) -> np.ndarray:
    """A random applied rotation ``Rz(roll) Rx(pitch) Ry(yaw)``: 70% N(0, sigma), 30% uniform, clipped."""
    if rng.random() < 0.7:
        pr = rng.normal(0.0, sigma_deg, 2)
    else:
        pr = rng.uniform(-max_deg, max_deg, 2)
    pr = np.clip(pr, -max_deg, max_deg)
    yaw = rng.uniform(-yaw_max_deg, yaw_max_deg)
    return R_cam_level_from_angles(math.radians(pr[0]), math.radians(pr[1]), math.radians(yaw))


def cutout(view: np.ndarray, rng: np.random.Generator, max_frac: float = 0.35) -> np.ndarray:
    """``view`` with one random rectangle (sides up to ``max_frac`` of the view's) set to a random grey.

    Random erasing (Zhong et al., AAAI 2020; DeVries & Taylor, 2017): the network cannot rely on any one part
    of a scene, such as a landmark it could recognise a training frame by.
    """
    h, w = view.shape
    rh, rw = (max(1, int(rng.uniform(0.1, max_frac) * n)) for n in (h, w))
    y0, x0 = int(rng.integers(0, h - rh + 1)), int(rng.integers(0, w - rw + 1))
    out = view.copy()
    out[y0 : y0 + rh, x0 : x0 + rw] = rng.uniform(0.05, 0.95)
    return out


def photometric(view: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random gain, offset, gamma, blur and noise on a (H, W) float32 view in 0..1."""
    valid = view > 0
    v = np.clip(view, 0.0, 1.0) ** rng.uniform(0.7, 1.4)
    v = v * rng.uniform(0.6, 1.4) + rng.uniform(-0.1, 0.1)
    if rng.random() < 0.3:
        v = cv2.GaussianBlur(v, (0, 0), rng.uniform(0.3, 1.2))
    v = v + rng.normal(0.0, rng.uniform(0.0, 0.03), v.shape).astype(np.float32)
    v = np.where(valid, v, 0.0)
    return np.clip(v, 0.0, 1.0).astype(np.float32)


def make_sample(frame: TrainFrame, R_applied: np.ndarray, cfg: AttitudeNetConfig) -> tuple[np.ndarray, dict]:
    """The canonical view of ``frame`` rotated by ``R_applied``, and the heads' targets.

    The camera's attitude becomes ``R_applied @ frame.R_cam_level``; the label is its decomposition.
    """
    view, _ = canonical_view(frame.image, frame.K, cfg, H_pre=H_cam_level(frame.K, R_applied))
    pitch, roll, yaw = angles_from_R_cam_level(R_applied @ frame.R_cam_level)
    tgt = targets_from_angles(pitch, roll, yaw)
    tgt.update(pitch_rad=pitch, roll_rad=roll, yaw_rad=yaw)
    return view, tgt


def make_batch(
    frames: list[TrainFrame],
    rng: np.random.Generator,
    batch: int,
    cfg: AttitudeNetConfig,
    args,
    augment: bool = True,
    extra: list[TrainFrame] | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """A random batch: (B, 1, H, W) float32 views and a dict of (B,) float32 targets.

    With ``extra`` frames (synthetic roots), each sample comes from ``frames`` (the real ones) with
    probability ``args.real_fraction`` and from ``extra`` otherwise, so a few real scenes are not
    drowned by a thousand synthetic ones. With ``args.pair_weight > 0`` each real frame drawn fills two
    consecutive places under two rotations (where two are left), listed in ``y["pairs"]`` ``(P, 2)``.
    """
    views, tgts, pairs = [], [], []
    paired = getattr(args, "pair_weight", 0.0) > 0
    # A pair fills two places: drawn with probability f / (2 - f), real frames still fill a fraction f.
    p_real = args.real_fraction / (2.0 - args.real_fraction) if paired else args.real_fraction
    while len(views) < batch:
        real = not extra or rng.random() < p_real
        pool = frames if real else extra
        frame = pool[rng.integers(len(pool))]
        # With the pair loss a real frame comes twice, under two rotations, where two places are left.
        n = 2 if paired and real and batch - len(views) >= 2 else 1
        if n == 2:
            pairs.append((len(views), len(views) + 1))
        for _ in range(n):
            R = sample_rotation(rng, args.sigma_deg, args.max_deg, args.yaw_max_deg)
            view, tgt = make_sample(frame, R, cfg)
            if augment:
                view = photometric(view, rng)
                if getattr(args, "cutout", 0.0) > 0 and rng.random() < args.cutout:
                    view = cutout(view, rng)
            views.append(view)
            tgts.append(tgt)
    x = torch.from_numpy(np.stack(views))[:, None]
    y = {k: torch.tensor([t[k] for t in tgts], dtype=torch.float32) for k in tgts[0]}
    if paired:
        y["pairs"] = torch.tensor(pairs, dtype=torch.long).reshape(-1, 2)
    return x, y


class BatchStream:
    """The training batches in order, each made on a second thread while the caller trains on the one before.

    ``make(rng)`` is called in turn with the one ``rng``, as a plain loop would call it, so the batches, and the
    weights trained on them, are the same; only the time changes (the warps and the photometric jitter run
    beside the network's step; OpenCV and numpy release the GIL for their array work). :attr:`rng_state` is
    the generator's state right after the last batch returned: what a checkpoint must save to resume there,
    not the state after the batch being made ahead.
    """

    def __init__(self, make, rng: np.random.Generator):
        self._make = make
        self._rng = rng
        self.rng_state = rng.bit_generator.state  # read before the thread starts to draw from it
        self._pool = ThreadPoolExecutor(max_workers=1)
        self._ahead = self._pool.submit(self._one)

    def _one(self):
        batch = self._make(self._rng)
        return batch, self._rng.bit_generator.state

    def next(self):
        """The next batch; the one after it starts at once."""
        batch, self.rng_state = self._ahead.result()
        self._ahead = self._pool.submit(self._one)
        return batch

    def close(self) -> None:
        """Wait for the batch being made ahead, and stop the thread."""
        self._pool.shutdown(wait=True)


def make_val_set(frames: list[TrainFrame], per_frame: int, sigma_deg: float, seed: int, cfg: AttitudeNetConfig):
    """Fixed validation samples: each frame warped by ``per_frame`` rotations, pitch, roll ~ N(0, sigma), no yaw."""
    rng = np.random.default_rng(seed)
    views, tgts = [], []
    for frame in frames:
        for _ in range(per_frame):
            p, r = np.radians(rng.normal(0.0, sigma_deg, 2))
            view, tgt = make_sample(frame, R_cam_level_from_angles(p, r), cfg)
            views.append(view)
            tgts.append(tgt)
    x = torch.from_numpy(np.stack(views))[:, None]
    y = {k: torch.tensor([t[k] for t in tgts], dtype=torch.float32) for k in tgts[0]}
    return x, y


def loss_fn(
    heads: dict[str, torch.Tensor], y: dict[str, torch.Tensor], aux_weight: float, pair_weight: float = 0.0
) -> tuple[torch.Tensor, dict]:
    """Laplace NLL on pitch and roll through ``g`` plus L1 (in degree-like units) on the raw heads.

    With ``y["pairs"]`` (``(P, 2)`` sample indices: one frame under two rotations) and ``pair_weight > 0``,
    plus ``pair_weight`` times the L1 error, deg, of the predicted pitch and roll *differences* within each
    pair against the labels' differences. A real frame's label takes its own attitude as level, which is
    wrong by that attitude (up to a few degrees); the difference of two of its labels is not, to first
    order (to second order, about half the product of the two rotations' difference and the frame's own
    tilt, in rad: about 0.15 deg for 7 and 2.5 deg). So the pairs teach how the horizon moves with a
    rotation with exact targets, where the absolute labels of real frames carry each frame's tilt.
    """
    ang = g_torch(heads)
    nll = laplace_nll_deg(ang["pitch_rad"], y["pitch_rad"], heads["log_b_pitch"]) + laplace_nll_deg(
        ang["roll_rad"], y["roll_rad"], heads["log_b_roll"]
    )
    deg = 180.0 / math.pi
    aux = (
        (heads["horizon_offset"] - y["horizon_offset"]).abs()
        + (heads["horizon_slope_rad"] - y["horizon_slope_rad"]).abs()
        + (heads["vp_y"] - y["vp_y"]).abs()
        + 0.1 * (heads["vp_x"] - y["vp_x"]).abs()
    ) * deg
    loss = nll.mean() + aux_weight * aux.mean()
    parts = {"nll": float(nll.mean().detach()), "aux_deg": float(aux.mean().detach())}
    pairs = y.get("pairs")
    if pair_weight > 0 and pairs is not None and len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        pair = sum(
            ((ang[k][a] - ang[k][b]) - (y[k][a] - y[k][b])).abs() * deg for k in ("pitch_rad", "roll_rad")
        ).mean()
        loss = loss + pair_weight * pair
        parts["pair_deg"] = float(pair.detach())
    return loss, parts


@torch.no_grad()
def _predict(model: AttitudeNet, x: torch.Tensor) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """The heads and the angles through ``g`` of views ``x``, in blocks of 128, eval mode."""
    model.eval()
    heads = {}
    for i in range(0, len(x), 128):
        out = model(x[i : i + 128])
        for k, v in out.items():
            heads.setdefault(k, []).append(v)
    heads = {k: torch.cat(v) for k, v in heads.items()}
    return heads, g_torch(heads)


def evaluate(
    model: AttitudeNet, x: torch.Tensor, y: dict[str, torch.Tensor], base: tuple[torch.Tensor, dict] | None = None
) -> dict[str, float]:
    """Median / p90 absolute pitch and roll errors (deg) and the median predicted std (deg).

    With ``base`` (the views of the validation frames unrotated, one per frame, and their targets, as
    :func:`make_val_set` with ``per_frame`` samples a frame in frame order), also the recovered rotation's
    median error, ``rec_*``: the prediction on a rotated view minus that on its unrotated frame, against
    the label's difference (the frames' own attitude cancels; ``bench/attitude.py``'s protocol).
    """
    heads, ang = _predict(model, x)
    res = {}
    for name in ("pitch", "roll"):
        err = torch.rad2deg(ang[f"{name}_rad"] - y[f"{name}_rad"]).abs().numpy()
        res[f"{name}_median_abs_err_deg"] = float(np.median(err))
        res[f"{name}_p90_abs_err_deg"] = float(np.percentile(err, 90))
        res[f"{name}_median_std_deg"] = float(np.median(math.sqrt(2.0) * np.exp(heads[f"log_b_{name}"].numpy())))
    if base is not None:
        _, ang0 = _predict(model, base[0])
        per_frame = len(x) // len(base[0])
        for name in ("pitch", "roll"):
            k = f"{name}_rad"
            d_pred = ang[k] - ang0[k].repeat_interleave(per_frame)
            d_true = y[k] - base[1][k].repeat_interleave(per_frame)
            res[f"rec_{name}_median_abs_err_deg"] = float(np.median(torch.rad2deg(d_pred - d_true).abs().numpy()))
    return res


# ---------------------------------------------------------------------------------------- main
def _number(low: float, high: float = math.inf, low_open: bool = False):
    """An argparse ``type``: a finite float in ``[low, high]`` (``(low, high]`` with ``low_open``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value > high or value < low or (low_open and value == low):
            interval = f"{'(' if low_open else '['}{low:g}, {high:g}{']' if math.isfinite(high) else ')'}"
            raise argparse.ArgumentTypeError(f"expected a number in {interval}, got {text}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    """Command-line flags of the training run (a value out of range is a usage error, not a traceback)."""
    from geomono.cli.common import positive_int, thread_count, torch_seed

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shared real data folder")
    p.add_argument(
        "--extra-root",
        type=Path,
        action="append",
        default=[],
        help="a KITTI root with attitude.csv (e.g. geomono synth output) added to training",
    )
    p.add_argument("--out", type=Path, default=REPO_ROOT / "detector" / "weights" / "attitude_net.pt")
    p.add_argument(
        "--real-fraction",
        type=_number(0.0, 1.0),
        default=0.5,
        help="with --extra-root: the fraction of each batch drawn from the real frames",
    )
    p.add_argument("--steps", type=positive_int, default=6000)
    p.add_argument("--batch", type=positive_int, default=32)
    p.add_argument("--lr", type=_number(0.0, low_open=True), default=2e-3)
    p.add_argument("--weight-decay", type=_number(0.0), default=1e-4)
    p.add_argument("--aux-weight", type=_number(0.0), default=0.3)
    p.add_argument(
        "--pair-weight",
        type=_number(0.0),
        default=0.0,
        help="weight of the loss on pitch / roll differences between two rotations of one real frame (0: off)",
    )
    p.add_argument(
        "--dashcam",
        action="store_true",
        help="also train on the 8 dashcam stills with known intrinsics, taken as level (load_dashcam_frames)",
    )
    p.add_argument(
        "--cutout",
        type=_number(0.0, 1.0),
        default=0.0,
        help="probability of erasing a random rectangle of a sample's view",
    )
    p.add_argument(
        "--orientation",
        action="store_true",
        help="give the network the view's local edge orientation beside its grey (orientation_channels)",
    )
    p.add_argument("--sigma-deg", type=_number(0.0, 45.0), default=1.5, help="training rotations: N(0, sigma) for 70%%")
    p.add_argument("--max-deg", type=_number(0.0, 45.0), default=5.0, help="... and uniform in +-max for 30%%, clipped")
    p.add_argument("--yaw-max-deg", type=_number(0.0, 45.0), default=5.0)
    p.add_argument("--val-per-frame", type=positive_int, default=100)
    p.add_argument("--eval-every", type=positive_int, default=250)
    p.add_argument("--seed", type=torch_seed, default=0)
    p.add_argument(
        "--threads",
        type=lambda text: positive_int(text) and thread_count(text),
        default=1,
        help="torch threads (the weights depend on it: a resume must give the same)",
    )
    p.add_argument("--resume", action="store_true", help="continue from OUT.last")
    return p


def net_config(args: argparse.Namespace) -> AttitudeNetConfig:
    """The network's config from the flags (``--orientation``); the rest is :class:`AttitudeNetConfig`'s."""
    return AttitudeNetConfig(orientation=args.orientation)


#: Flags a resume may change: they do not change the training (the cadence of the log and checkpoints). Not
#: ``--threads``: torch's backward sums in another order on another thread count (gradients differ by about 4e-4),
#: so the weights depend on it as on ``--seed``.
RESUME_FREE_FLAGS = ("resume", "eval_every")


def run_flags(args: argparse.Namespace) -> dict:
    """The flags that make the training what it is (``OUT.last`` records them; a resume must give the same)."""
    return {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items() if k not in RESUME_FREE_FLAGS}


def _trim_log(log_path: Path, step: int) -> None:
    """Keep the log's lines of steps up to ``step`` (none for a fresh run).

    A rerun into the same ``--out`` appended to the old run's lines, and a run killed between a line and its
    checkpoint left that step twice.
    """
    if not log_path.is_file():
        return
    kept = []
    if step > 0:
        for line in log_path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a torn line (the last one, of a run killed while writing it)
                continue
            if isinstance(rec, dict) and isinstance(rec.get("step"), int) and rec["step"] <= step:
                kept.append(line)
    write_file_atomic(log_path, "".join(line + "\n" for line in kept))


def check_resume_flags(last: Path, saved: dict | None, now: dict) -> None:
    """Raise InputError unless a resume's flags are those of the run it continues.

    The schedule (``--steps``, ``--lr``) is restored from the checkpoint and the batches from its generator,
    so another value would be silently ignored or, for ``--steps``, fail past the old end.
    """
    if saved is None:
        raise InputError(f"{last}: records no flags (written by an older geomono), so a resume cannot be checked")
    if "threads" not in saved:  # written when --threads was free (before session 28): its count was not kept
        now = {k: v for k, v in now.items() if k != "threads"}
    for key in sorted(set(saved) | set(now)):
        if saved.get(key) != now.get(key):
            flag = "--" + key.replace("_", "-")
            raise InputError(
                f"{last}: cannot resume: {flag} {saved.get(key)!r} in the checkpoint, {now.get(key)!r} now "
                "(a resume continues the same run; start another with another --out)"
            )


def main(argv: list[str] | None = None) -> int:
    """Train; write ``OUT`` (final weights), ``OUT.last`` (resumable state) and ``OUT.log.jsonl``."""
    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    cfg = net_config(args)
    train, val = load_real_frames(args.data, cfg)
    if args.dashcam:
        train = train + load_dashcam_frames(args.data, cfg)
    extra = [f for root in args.extra_root for f in load_root_frames(root, cfg)]
    train = train + [f.flipped() for f in train]
    extra = extra + [f.flipped() for f in extra]
    print(
        f"train frames (with mirrors): {len(train)} real, {len(extra)} from --extra-root; "
        f"validation frames: {len(val)}",
        file=sys.stderr,
    )
    x_val, y_val = make_val_set(val, args.val_per_frame, 1.0, args.seed + 1, cfg)
    val_base = make_val_set(val, 1, 0.0, 0, cfg)  # each validation frame unrotated

    model = AttitudeNet(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=args.lr, total_steps=args.steps, pct_start=0.1)
    last = args.out.with_suffix(args.out.suffix + ".last")
    log_path = args.out.with_suffix(args.out.suffix + ".log.jsonl")
    step = 0
    if args.resume and last.is_file():
        try:
            state = torch.load(last, map_location="cpu", weights_only=False)  # our own resumable state
        except Exception as exc:  # noqa: BLE001 - a damaged file is one line, not a traceback
            raise InputError(f"{last}: cannot resume, not a readable checkpoint ({type(exc).__name__})") from None
        check_resume_flags(last, state.get("flags"), run_flags(args))
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        sched.load_state_dict(state["sched"])
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        step = state["step"]
        print(f"resumed at step {step}", file=sys.stderr)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _trim_log(log_path, step)  # a fresh run starts the log afresh; a resume drops lines past its step
    t_start = time.time()
    from tqdm import tqdm

    bar = tqdm(total=args.steps, initial=step, file=sys.stderr, mininterval=10)
    batches = BatchStream(lambda g: make_batch(train, g, args.batch, cfg, args, extra=extra), rng)
    while step < args.steps:
        model.train()
        x, y = batches.next()
        loss, parts = loss_fn(model(x), y, args.aux_weight, args.pair_weight)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        sched.step()
        step += 1
        bar.update(1)
        if step % args.eval_every == 0 or step == args.steps:
            metrics = evaluate(model, x_val, y_val, val_base)
            rec = {
                "step": step,
                "loss": float(loss.detach()),
                **parts,
                "lr": sched.get_last_lr()[0],
                "elapsed_s": round(time.time() - t_start, 1),
                **{f"val_{k}": v for k, v in metrics.items()},
            }
            with open(log_path, "a") as fh:
                fh.write(json.dumps(rec) + "\n")
            bar.write(json.dumps(rec), file=sys.stderr)
            atomic_save(  # a kill while writing keeps the previous state
                {
                    "model": model.state_dict(),
                    "opt": opt.state_dict(),
                    "sched": sched.state_dict(),
                    "rng": batches.rng_state,
                    "torch_rng": torch.get_rng_state(),
                    "step": step,
                    "flags": run_flags(args),
                },
                last,
            )
    bar.close()
    batches.close()
    metrics = evaluate(model, x_val, y_val, val_base)
    meta = {
        "steps": args.steps,
        "seed": args.seed,
        "train_frames": [f.name for f in train],
        "extra_roots": [str(r) for r in args.extra_root],
        "extra_frames": len(extra),
        "val_frames": [f.name for f in val],
        "val_sigma_deg": 1.0,
        "val_per_frame": args.val_per_frame,
        "command": " ".join(["python -m detector.attitude_train", *(argv if argv is not None else sys.argv[1:])]),
        **{f"val_{k}": v for k, v in metrics.items()},
    }
    save_checkpoint(args.out, model, meta)
    print(json.dumps(meta, indent=1), file=sys.stderr)
    return 0


if __name__ == "__main__":
    from geomono.errors import GeomonoError

    try:
        sys.exit(main())
    except GeomonoError as exc:
        print(f"detector.attitude_train: error: {exc}", file=sys.stderr)
        sys.exit(1)
