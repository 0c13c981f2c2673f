"""Training: data -> model, with checkpoints, resume, seeds, periodic validation, and DistributedDataParallel.

Runs as one process (``python -m geomono train``) or under ``torchrun --nproc_per_node N`` (gloo on the
CPU, nccl on GPUs): each process takes its share of every batch through a ``DistributedSampler``; rank
0 alone writes checkpoints, logs and validation results. A checkpoint (``OUT/last.pt``) is a dict of
state_dicts and plain numbers, loaded with ``torch.load(..., weights_only=True)``; ``resume`` continues
from the exact step (the sampler's order is a function of the seed and the epoch). A resume with more
``epochs`` stretches the cosine schedule to the new total, so from the resumed step on the learning rate is the
new schedule's: higher than the old run's would have been there (a warm restart, unless the step lies in the
warm-up).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from detector.config import InputConfig, ModelConfig, TrainConfig
from detector.dataset import KittiDetectionDataset
from detector.infer import Detector, atomic_save, load_checkpoint, save_weights
from detector.losses import detection_loss
from detector.model import CenterNet3D
from geomono import interrupts
from geomono.errors import DetectorError, InputError, write_file_atomic
from geomono.kitti import write_labels

#: ``evaluate(gt_dir, det_dir) -> {name: AP...}``: the validation hook (``geomono.metrics.kitti_ap`` when present).
EvaluateFn = Callable[[Path, Path], dict]


@dataclass(frozen=True)
class TrainData:
    """Where the samples are.

    Attributes
    ----------
    root : Path
        KITTI object root for training.
    val_root : Path or None
        KITTI object root for validation (None: no validation).
    train_list, val_list : Path or None
        Split files (one stem a line); None: every frame of the root.
    label_dir : str
        ``label_2`` (camera frame) or ``label_level``.
    """

    root: Path
    val_root: Path | None = None
    train_list: Path | None = None
    val_list: Path | None = None
    label_dir: str = "label_2"


def _worker_errors_unwrapped(loader):
    """``loader``'s batches; a geomono error raised in a worker process comes out as its own one line.

    torch re-raises a worker's exception with the worker's whole traceback in the message ("Caught ImageReadError
    in DataLoader worker process 0. Original Traceback ..."), which the command line printed as its error line.
    """
    from geomono.errors import GeomonoError

    it = iter(loader)
    while True:
        try:
            batch = next(it)
        except StopIteration:
            return
        except GeomonoError as exc:
            text = str(exc)
            if "Original Traceback" not in text:
                raise
            last = [line for line in text.splitlines() if line.strip()][-1]
            # the traceback's last line names the class, qualified or not: "geomono.errors.ImageReadError: ..."
            named = re.match(rf"^(?:[\w.]+\.)?{type(exc).__name__}: (.*)$", last)
            raise type(exc)(named.group(1) if named else last) from None
        yield batch


def _data_record(data: TrainData, stems: list[str]) -> dict:
    """What a checkpoint records of its training data (a resume on other data is refused).

    ``frames``: the number of training frames and a SHA-256 of their stems in order; the paths alone let a resume
    train on a list file rewritten with other frames, or a root with frames added or removed (the schedule
    changed with it).
    """
    import hashlib

    return {
        "root": str(Path(data.root).resolve()),
        "train_list": None if data.train_list is None else str(Path(data.train_list).resolve()),
        "label_dir": data.label_dir,
        "frames": f"{len(stems)} frames, sha256 {hashlib.sha256(chr(10).join(stems).encode()).hexdigest()[:16]}",
    }


@dataclass(frozen=True)
class TrainResult:
    """What a run produced (``model``: the trained network, unwrapped from DDP)."""

    out_dir: Path
    steps: int
    epochs: int
    seconds: float
    last_metrics: dict
    model: torch.nn.Module | None = None
    steps_this_run: int | None = None  # ``steps`` less the resumed checkpoint's


# ---------------------------------------------------------------------------------------------- distributed
def _dist_setup() -> tuple[int, int, torch.device]:
    """(rank, world size, device); initialises the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available()
    device = torch.device(f"cuda:{local}") if cuda else torch.device("cpu")
    if cuda:
        torch.cuda.set_device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    return rank, world, device


def _collate(samples: list[dict]) -> dict:
    out = {}
    for key in samples[0]:
        vals = [s[key] for s in samples]
        out[key] = torch.stack(vals) if isinstance(vals[0], torch.Tensor) else torch.tensor(vals)
    return out


def _lr_at(step: int, total: int, base: float, warmup: int = 100) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to 5 % of ``base`` (a shorter run never reaches it)."""
    if step < warmup:
        return base * (step + 1) / warmup
    t = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * t)))


# ---------------------------------------------------------------------------------------------- validation
def default_evaluate() -> EvaluateFn | None:
    """KITTI AP (R40/R11, 2D/BEV/3D/AOS) by ``geomono.metrics.kitti_ap``, as the JSON of ``geomono eval``."""
    try:
        from geomono.metrics import kitti_ap
    except ImportError:  # pragma: no cover - the evaluator ships with geomono
        return None

    def evaluate(gt_dir: Path, det_dir: Path) -> dict:
        folders = kitti_ap.read_label_folders(gt_dir, det_dir)
        return kitti_ap.evaluate(folders.gt, folders.det).to_dict()

    return evaluate


#: What a training run writes as it goes (a fresh run refuses a folder holding them).
RUN_LOGS = ("log.jsonl", "metrics.jsonl")


class _StopRequests:
    """Ctrl-C and SIGTERM as KeyboardInterrupt, but not inside a training step or a checkpoint (one process only).

    A signal during a step (``in_step``) or a checkpoint's write (:meth:`held`) is held until it is done, so
    that the interrupted run's checkpoint is whole and never holds a half-applied optimiser step; elsewhere
    (loading, validation) it interrupts at once.
    """

    def __init__(self) -> None:
        self.in_step = False
        self.pending = False
        self._old: dict = {}

    def install(self, active: bool) -> None:
        if active and threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}

    @property
    def installed(self) -> bool:
        """Whether the signals are this object's (one process; under torchrun they are not)."""
        return bool(self._old)

    def _handle(self, signum, frame) -> None:
        interrupts.note(signum)  # the exit code says which (130 Ctrl-C, 143 SIGTERM)
        if self.in_step:
            self.pending = True
        else:
            raise KeyboardInterrupt

    def step_done(self) -> None:
        self.in_step = False
        if self.pending:
            raise KeyboardInterrupt

    @contextmanager
    def held(self):
        """Signals wait for the block's end (a checkpoint being written)."""
        outer = self.in_step
        self.in_step = True
        try:
            yield
        finally:
            self.in_step = outer
        if not outer and self.pending:
            raise KeyboardInterrupt

    def restore(self) -> None:
        for s, handler in self._old.items():
            signal.signal(s, handler)
        self._old = {}


def _quiet_stop_signals(worker_id: int) -> None:
    """A loader worker stops on SIGTERM with exit code 0, which torch does not report as a failure.

    Sent to the whole process group (``timeout``, a batch scheduler), SIGTERM killed the workers, and
    torch's SIGCHLD check raised "DataLoader worker ... killed by signal" inside the training step, before
    the training process could save it. The training process decides (its own handler); torch's shutdown
    of a worker, which sends it SIGTERM, still ends it (ignoring the signal left it alive for ever).
    """
    signal.signal(signal.SIGTERM, lambda signum, frame: os._exit(0))


def validate(
    model: CenterNet3D,
    input_cfg: InputConfig,
    dataset: KittiDetectionDataset,
    out_dir: Path,
    evaluate: EvaluateFn | None,
    score_threshold: float = 0.05,
    progress: bool = True,
    depth_confidence: bool = True,
    flip_test: bool = True,
) -> dict:
    """Detect on every validation frame, write ``out_dir/det`` (and ``gt``), score them.

    Returns the evaluator's dict (when there is one) plus ``orientation``: the median absolute
    orientation error (deg) of both orientation heads on Cars (truncation <= 0.3, occlusion <= 1) that
    have a Car peak (heatmap score >= 0.3) within max(1.5 m, 10 % of the depth) in the bird's-eye view, the
    number of such cars, and their median relative depth error. This is the measurement that picks
    the decoded head. ``depth_confidence=False``: detections scored by the heatmap peak alone;
    ``flip_test=False``: the network run once per frame, without mirror averaging (see :class:`Detector`).
    """
    from tqdm import tqdm

    det_dir, gt_dir = out_dir / "det", out_dir / "gt"
    for folder in (det_dir, gt_dir):
        folder.mkdir(parents=True, exist_ok=True)
        for stale in folder.glob("*.txt"):  # an earlier validation's frames would be scored with these
            stale.unlink()
    was_training = model.training
    detector = Detector(model, input_cfg, next(model.parameters()).device, depth_confidence, flip_test)
    err_sc, err_mb, depth_rel = [], [], []
    n_gt = 0
    car = model.cfg.classes.index("Car")
    for i in tqdm(range(len(dataset)), desc="validate", disable=not progress, file=sys.stderr, leave=False):
        image, intr, t_cam, labels = dataset.load(i)
        stem = dataset.frames[i][0]
        dets, arrays = detector.detect_with_arrays(image, intr, t_cam, score_threshold)
        write_labels(det_dir / f"{stem}.txt", [d.to_kitti() for d in dets])
        write_labels(gt_dir / f"{stem}.txt", labels)
        for lab in labels:
            if lab.type != "Car" or lab.truncated > 0.3 or lab.occluded > 1:
                continue
            n_gt += 1
            loc = np.asarray(lab.location) + t_cam
            ok = (arrays["class_id"] == car) & (arrays["heat_score"] >= 0.3)
            if not ok.any():
                continue
            d = np.linalg.norm(arrays["location_m"][:, [0, 2]] - loc[[0, 2]], axis=1)
            d[~ok] = np.inf
            j = int(np.argmin(d))
            if d[j] > max(1.5, 0.1 * loc[2]):
                continue
            alpha = lab.alpha
            err_sc.append(abs((arrays["alpha_sincos_rad"][j] - alpha + np.pi) % (2 * np.pi) - np.pi))
            err_mb.append(abs((arrays["alpha_multibin_rad"][j] - alpha + np.pi) % (2 * np.pi) - np.pi))
            depth_rel.append(abs(arrays["location_m"][j, 2] - loc[2]) / loc[2])
    model.train(was_training)
    metrics: dict = {}
    if evaluate is not None:
        metrics = dict(evaluate(gt_dir, det_dir))
    metrics["orientation"] = {
        "cars": n_gt,
        "matched": len(err_sc),
        "sincos_median_err_deg": float(np.degrees(np.median(err_sc))) if err_sc else None,
        "multibin_median_err_deg": float(np.degrees(np.median(err_mb))) if err_mb else None,
        "sincos_within_30deg": float(np.mean(np.array(err_sc) < np.radians(30))) if err_sc else None,
        "multibin_within_30deg": float(np.mean(np.array(err_mb) < np.radians(30))) if err_mb else None,
        "depth_median_rel_err": float(np.median(depth_rel)) if depth_rel else None,
    }
    return metrics


# ---------------------------------------------------------------------------------------------- training
def init_from(model: torch.nn.Module, state: dict[str, torch.Tensor], source: str) -> list[str]:
    """Load ``state`` into ``model`` for fine-tuning; returns the names of the tensors that were extended.

    Equal shapes are copied. A tensor of ``state`` that is a leading slice of the model's along the
    first axis (a head's output conv before a new head was appended, :func:`detector.heads.regression_heads`)
    fills those rows and leaves the others at their fresh initialisation. Any other difference is an error.
    """
    own = model.state_dict()
    if set(own) != set(state):
        diff = sorted(set(own) ^ set(state))
        raise DetectorError(f"{source}: weights do not fit the model (tensors {', '.join(diff[:3])} differ)")
    extended = []
    with torch.no_grad():
        for name, dst in own.items():
            src = state[name]
            if src.shape == dst.shape:
                dst.copy_(src)
            elif src.dim() == dst.dim() >= 1 and src.shape[1:] == dst.shape[1:] and src.shape[0] < dst.shape[0]:
                dst[: src.shape[0]].copy_(src)
                extended.append(name)
            else:
                raise DetectorError(
                    f"{source}: {name} has shape {tuple(src.shape)}, the model needs {tuple(dst.shape)}"
                )
    return extended


#: The training settings a ``--resume`` must find unchanged in the checkpoint.
RESUME_TRAIN_FIELDS = ("batch_size", "lr", "seed", "weight_decay")


def _log_records(path: Path) -> list[tuple[str, dict]]:
    """``(line, record)`` of a training log's whole JSON objects (a torn last line is none); none without the file."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict):
            out.append((line, record))
    return out


def _drop_log_lines_after(path: Path, step: int) -> None:
    """Keep the lines of ``log.jsonl`` up to ``step`` (and a torn last line out): a resume logs the rest again."""
    if not path.is_file():
        return
    kept = [line for line, record in _log_records(path) if record.get("step", 0) <= step]
    write_file_atomic(path, "".join(line + "\n" for line in kept))


def _metrics_at(path: Path, step: int) -> dict | None:
    """The validation ``metrics.jsonl`` holds at ``step``, None if none (a torn last line is not one)."""
    return next((record for _, record in _log_records(path) if record.get("step") == step), None)


def _has_metrics_at(path: Path, step: int) -> bool:
    """Whether ``metrics.jsonl`` holds a validation at ``step`` (a torn last line is not one)."""
    return _metrics_at(path, step) is not None


def train(
    data: TrainData,
    out_dir: str | Path,
    model_cfg: ModelConfig | None = None,
    input_cfg: InputConfig | None = None,
    train_cfg: TrainConfig | None = None,
    resume: bool = False,
    init_weights: str | Path | None = None,
    evaluate: EvaluateFn | None = None,
    threads: int | None = None,
    progress: bool = True,
) -> TrainResult:
    """Train the detector; checkpoints and logs in ``out_dir``.

    Files: ``last.pt`` (checkpoint, every ``checkpoint_every_steps`` and each epoch), ``weights.pt``
    (model + configs, what ``geomono detect --weights`` takes), ``log.jsonl`` (losses), ``metrics.jsonl``
    (validation), ``val/epoch_NNN/{det,gt}``.
    """
    from tqdm import tqdm

    model_cfg = model_cfg or ModelConfig()
    input_cfg = input_cfg or InputConfig()
    tcfg = train_cfg or TrainConfig()
    out = Path(out_dir)
    rank, world, device = _dist_setup()
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(tcfg.seed + rank)
    main = rank == 0
    if not resume and (out / "last.pt").is_file():
        # appending a second run's logs to the first's, and overwriting its checkpoint, mixed the two
        raise InputError(f"{out}: holds a training run (last.pt); --resume continues it, or give another --out")
    if not resume and any((out / name).is_file() and (out / name).stat().st_size for name in RUN_LOGS):
        raise InputError(
            f"{out}: holds the logs of an earlier training run that left no checkpoint; give another --out"
        )

    ds = KittiDetectionDataset(data.root, model_cfg, input_cfg, data.train_list, data.label_dir, True, tcfg.seed)
    stems = [stem for stem, _ in ds.frames]
    val_ds = None
    if data.val_root is not None:
        val_ds = KittiDetectionDataset(data.val_root, model_cfg, input_cfg, data.val_list, data.label_dir, False)
        if main:
            val_ds.check_frames(progress)
    if len(ds) // world < max(1, tcfg.batch_size // world):
        # every batch is dropped as incomplete: no step is ever taken (the loop would never end)
        per = f" ({world} processes: {len(ds) // world} frames and a batch of {max(1, tcfg.batch_size // world)} each)"
        raise InputError(
            f"--batch-size {tcfg.batch_size} is more than the {len(ds)} training frames of {data.root}"
            + (per if world > 1 else "")
        )
    if main:
        out.mkdir(parents=True, exist_ok=True)

    model = CenterNet3D(model_cfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, weight_decay=tcfg.weight_decay)
    start_epoch, step, skip_batches = 0, 0, 0
    ckpt_path = out / "last.pt"
    if resume:
        if not ckpt_path.is_file():
            raise DetectorError(f"{ckpt_path}: no checkpoint to resume from")
        if init_weights is not None:
            raise InputError("--init starts a new run and --resume continues one: give one of them")
        try:
            ckpt = load_checkpoint(ckpt_path, map_location=device)
            fields = ("model", "optimizer", "epoch", "step", "batch_in_epoch", "model_cfg", "input_cfg")
            if not isinstance(ckpt, dict) or any(k not in ckpt for k in fields):
                raise KeyError("not a training checkpoint")
        except Exception as exc:  # noqa: BLE001 - a damaged or foreign file is one line, not a traceback
            raise DetectorError(f"{ckpt_path}: cannot resume, not a readable training checkpoint ({exc})") from None
        # None: a checkpoint of an older geomono; what it does not record (an older one's frames) is not compared
        saved_data = ckpt.get("data")
        now_data = {k: v for k, v in _data_record(data, stems).items() if saved_data is None or k in saved_data}
        if saved_data is not None and saved_data != now_data:
            diff = [
                f"{k} {saved_data.get(k)!r} in the checkpoint, {v!r} now"
                for k, v in now_data.items()
                if saved_data.get(k) != v
            ]
            raise DetectorError(f"{ckpt_path}: checkpoint was made with other training data ({'; '.join(diff)})")
        # What an exact continuation needs unchanged (epochs and max_steps may grow): the model, the input
        # pipeline, and the optimiser's rate, batch and seed.
        saved_train = {k: v for k, v in ckpt.get("train_cfg", {}).items() if k in RESUME_TRAIN_FIELDS}
        for what, saved, now in (
            ("model", ModelConfig.from_dict(ckpt["model_cfg"]), model_cfg),
            ("input", InputConfig.from_dict(ckpt["input_cfg"]), input_cfg),
            ("training", saved_train, {k: getattr(tcfg, k) for k in saved_train}),  # what the checkpoint records
        ):
            a = saved if isinstance(saved, dict) else asdict(saved)
            b = now if isinstance(now, dict) else asdict(now)
            diff = [f"{k} {a[k]!r} in the checkpoint, {b[k]!r} now" for k in a if a[k] != b[k]]
            if diff:
                raise DetectorError(
                    f"{ckpt_path}: checkpoint was made with another {what} configuration ({'; '.join(diff)})"
                )
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        start_epoch, step, skip_batches = int(ckpt["epoch"]), int(ckpt["step"]), int(ckpt["batch_in_epoch"])
    elif init_weights is not None:
        from detector.infer import load_weights

        init_model, _, _ = load_weights(init_weights)
        init_from(model, init_model.state_dict(), str(init_weights))

    net: torch.nn.Module = model
    if world > 1:
        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    per_rank = max(1, tcfg.batch_size // world)
    sampler = torch.utils.data.DistributedSampler(ds, world, rank, shuffle=True, seed=tcfg.seed, drop_last=True)
    batches_per_epoch = max(1, len(sampler) // per_rank)
    # the LR schedule, from the epochs given now (a resume with more of them stretches it); max_steps only stops early
    schedule_steps = tcfg.epochs * batches_per_epoch
    total_steps = schedule_steps if tcfg.max_steps is None else min(schedule_steps, tcfg.max_steps)

    saved_step = [step]  # the step of the last checkpoint written (or resumed from; 0: none needed)
    stop = _StopRequests()

    def checkpoint(epoch: int, batch_in_epoch: int) -> None:
        if not main:
            return
        with stop.held():  # a Ctrl-C waits for the files: the interrupted run then saves this step whole
            _save_checkpoint(epoch, batch_in_epoch)
            saved_step[0] = step

    def _save_checkpoint(epoch: int, batch_in_epoch: int) -> None:
        atomic_save(
            {
                "model": model.state_dict(),
                "optimizer": opt.state_dict(),
                "epoch": epoch,
                "step": step,
                "batch_in_epoch": batch_in_epoch,
                "model_cfg": model_cfg.to_dict(),
                "input_cfg": input_cfg.to_dict(),
                "train_cfg": {k: v for k, v in asdict(tcfg).items() if k != "loss"},
                "data": _data_record(data, stems),
            },
            ckpt_path,
        )
        save_weights(out / "weights.pt", model, model_cfg, input_cfg, step=step, epoch=epoch)

    def run_validation(epoch: int) -> dict:
        vdir = out / "val" / f"epoch_{epoch:03d}"
        m = validate(model, input_cfg, val_ds, vdir, evaluate, progress=progress)
        m = {"epoch": epoch, "step": step, **m}
        with open(out / "metrics.jsonl", "a") as f:
            f.write(json.dumps(m) + "\n")
        for old in sorted((out / "val").glob("epoch_*"))[:-2]:
            shutil.rmtree(old, ignore_errors=True)
        return m

    t0 = time.time()
    first_step = step
    metrics: dict = {}
    if main and val_ds is not None and resume and skip_batches == 0 and start_epoch > 0 and step < total_steps:
        # the checkpoint of an epoch's end is written before its validation: a stop during the validation
        # leaves it owed (its metrics line was lost); the last epoch's is run after the loop in any case
        if start_epoch % tcfg.val_every_epochs == 0 and not _has_metrics_at(out / "metrics.jsonl", step):
            metrics = run_validation(start_epoch)
    if main and resume:
        _drop_log_lines_after(out / "log.jsonl", step)  # those steps are taken again from the checkpoint
    log = open(out / "log.jsonl", "a") if main else None  # noqa: SIM115 - kept open for the run
    bar = tqdm(total=total_steps, initial=step, desc="train", disable=not (main and progress), file=sys.stderr)
    epoch = start_epoch
    done_batches = skip_batches  # batches of the current epoch taken so far
    stop.install(world == 1)
    try:
        while step < total_steps:
            ds.set_epoch(epoch)
            sampler.set_epoch(epoch)
            order = list(sampler)[skip_batches * per_rank : batches_per_epoch * per_rank]
            loader = torch.utils.data.DataLoader(
                torch.utils.data.Subset(ds, order),
                batch_size=per_rank,
                shuffle=False,
                num_workers=tcfg.workers,
                collate_fn=_collate,
                drop_last=True,
                persistent_workers=False,
                worker_init_fn=_quiet_stop_signals,  # a SIGTERM to the process group: the main process decides
            )
            net.train()
            stopped_at = None
            b = skip_batches - 1
            for b, batch in enumerate(_worker_errors_unwrapped(loader), start=skip_batches):
                if step >= total_steps:
                    stopped_at = b
                    break
                stop.in_step = True  # a Ctrl-C or SIGTERM waits for the step: a half-applied one would be saved
                for group in opt.param_groups:
                    group["lr"] = _lr_at(step, schedule_steps, tcfg.lr)
                batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
                outputs = net(batch["image"])
                loss, parts = detection_loss(outputs, batch, model_cfg, tcfg.loss)
                finite = bool(torch.isfinite(loss.detach()))
                if world > 1:  # every rank stops together (one alone would leave the others waiting in backward)
                    flag = torch.tensor([1.0 if finite else 0.0], device=device)
                    dist.all_reduce(flag, op=dist.ReduceOp.MIN)
                    finite = bool(flag.item() > 0.0)
                if not finite:
                    # (a resume keeps the run's settings: another --lr is a new run, in another --out)
                    kept = (
                        f"{out / 'last.pt'} holds the last checkpoint before it"
                        if (out / "last.pt").is_file()
                        else "no checkpoint was saved before it"
                    )
                    raise DetectorError(
                        f"training diverged at step {step + 1}: the loss is {float(loss.detach())}; {kept} (a lower "
                        "--lr? that is a new run: give another --out)"
                    )
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
                opt.step()
                step += 1
                bar.update(1)
                bar.set_postfix(loss=f"{float(loss.detach()):.3f}", hm=f"{parts['heatmap']:.3f}", ep=epoch)
                if main and (step % 10 == 0 or step == 1):
                    lr = opt.param_groups[0]["lr"]
                    rec = {"step": step, "epoch": epoch, "loss": float(loss.detach()), "lr": lr, **parts}
                    log.write(json.dumps(rec) + "\n")
                    log.flush()
                if step % tcfg.checkpoint_every_steps == 0:
                    checkpoint(epoch, b + 1)
                done_batches = b + 1
                stop.step_done()
            if stopped_at is None and step >= total_steps and b + 1 < batches_per_epoch:
                stopped_at = b + 1
            if stopped_at is not None:  # max_steps reached inside the epoch: remember where
                checkpoint(epoch, stopped_at)
                break
            skip_batches = 0
            epoch += 1
            done_batches = 0
            checkpoint(epoch, 0)
            if main and val_ds is not None and (epoch % tcfg.val_every_epochs == 0 or step >= total_steps):
                metrics = run_validation(epoch)
            if world > 1:
                dist.barrier()
        if world > 1:
            dist.barrier()
        if main and val_ds is not None and metrics.get("step") != step:
            # a finished run resumed ("nothing to train") has its last validation already: it was run and logged
            # again, a second line of the same step
            stored = _metrics_at(out / "metrics.jsonl", step)
            metrics = stored if stored is not None else run_validation(epoch)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: the steps since the last checkpoint are kept (--resume)
        # (under torchrun the interrupt may land inside a step: the last periodic checkpoint stands)
        stop.in_step, stop.pending = False, False
        if stop.installed and step > saved_step[0]:
            checkpoint(epoch, done_batches)
        if main and saved_step[0] > 0:
            print(f"geomono train: step {saved_step[0]} is saved in {ckpt_path}; --resume continues", file=sys.stderr)
        raise
    finally:
        stop.restore()
        bar.close()
        if log is not None:
            log.close()
    if world > 1:
        dist.destroy_process_group()
    return TrainResult(out, step, epoch, time.time() - t0, metrics, model, step - first_step)
