"""Training runs, resumes to the same weights, validates through a hook, and runs under torchrun (2 gloo processes)."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from detector.config import InputConfig, ModelConfig, TrainConfig
from detector.infer import load_weights
from detector.model import CenterNet3D
from detector.train import TrainData, train
from geomono.errors import DetectorError, InputError

REPO = Path(__file__).resolve().parents[2]
TINY_MODEL = ModelConfig(stem_channels=8, stage_channels=(8, 8, 16, 16), neck_channels=8, head_channels=8)
TINY_INPUT = InputConfig(input_width_px=128, crop_width_px=128, crop_height_px=64)


def _split(tmp_path, stems):
    p = tmp_path / "list.txt"
    p.write_text("\n".join(stems) + "\n")
    return p


def test_resume_gives_the_same_weights_as_an_uninterrupted_run(kitti_object_root, tmp_path):
    data = TrainData(kitti_object_root, train_list=_split(tmp_path, ["000000", "000001", "000002", "000003"]))
    full = TrainConfig(epochs=2, batch_size=2, seed=5, max_steps=4, checkpoint_every_steps=2)
    ra = train(data, tmp_path / "a", TINY_MODEL, TINY_INPUT, full, threads=1, progress=False)
    cut = TrainConfig(epochs=2, batch_size=2, seed=5, max_steps=3, checkpoint_every_steps=2)
    assert train(data, tmp_path / "b", TINY_MODEL, TINY_INPUT, cut, threads=1, progress=False).steps == 3
    rb = train(data, tmp_path / "b", TINY_MODEL, TINY_INPUT, full, resume=True, threads=1, progress=False)
    assert ra.steps == rb.steps == 4
    wa = torch.load(tmp_path / "a" / "weights.pt", weights_only=True)["model"]
    wb = torch.load(tmp_path / "b" / "weights.pt", weights_only=True)["model"]
    assert torch.load(tmp_path / "b" / "last.pt", weights_only=True)["step"] == 4
    for k in wa:
        assert torch.allclose(wa[k].float(), wb[k].float(), atol=1e-6), k
    # the optimiser moved every parameter; BatchNorm's running statistics change without any step, so they do
    # not count (with them, a loop that never called opt.step() passed)
    torch.manual_seed(5)
    fresh = CenterNet3D(TINY_MODEL)
    init = fresh.state_dict()
    params = [k for k, _ in fresh.named_parameters()]
    assert len(params) > 20
    unmoved = [k for k in params if torch.allclose(init[k].float(), wa[k].float())]
    assert not unmoved, unmoved


def test_a_few_dozen_steps_overfit_two_synthetic_frames(tmp_path):
    # the objective, its gradients and the optimiser together: on two fixed frames (no augmentation) the loss
    # must fall, the heatmap's focal term with it, and stay a loss (>= 0); a missing opt.step(), a sign error in
    # a term or a target the heads cannot fit leaves it flat or sends it below zero
    from geomono.synth import SynthConfig, write_dataset

    root = tmp_path / "synth"
    write_dataset(root, 2, seed=3, cfg=SynthConfig(effects=False), preview=False)
    fixed = dataclasses.replace(TINY_INPUT, crop_height_px=32, scale_range=(1.0, 1.0), flip_prob=0.0)  # 128 x 32
    tc = TrainConfig(epochs=40, batch_size=2, lr=1e-2, seed=0, max_steps=40, checkpoint_every_steps=1000)
    r = train(TrainData(root), tmp_path / "o", TINY_MODEL, fixed, tc, threads=1, progress=False)
    assert r.steps == 40
    log = [json.loads(line) for line in (tmp_path / "o" / "log.jsonl").read_text().splitlines()]
    first, last = log[0], log[-1]
    assert (first["step"], last["step"]) == (1, 40)
    assert last["loss"] < 0.5 * first["loss"], (first, last)
    assert 0.0 < last["heatmap"] < 0.5 * first["heatmap"], (first, last)
    for name in ("offset", "depth", "sincos", "multibin"):
        assert last[name] < first[name], name


INTERRUPTED_RUN = """
import sys, torch
sys.path.insert(0, {tests!r})
from test_train import TINY_INPUT, TINY_MODEL, TrainConfig, TrainData, train
from pathlib import Path
from geomono import interrupts
data = TrainData(Path({root!r}), train_list=Path({split!r}))
cfg = TrainConfig(epochs=1000, batch_size=2, seed=5, checkpoint_every_steps=1000, workers={workers})
try:
    train(data, Path({out!r}), TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
except KeyboardInterrupt:
    sys.exit(interrupts.exit_code())
"""


@pytest.mark.parametrize(("sig", "workers"), [("SIGTERM", 0), ("SIGINT", 0), ("SIGTERM", 1)])
def test_ctrl_c_or_sigterm_keeps_the_steps_taken_and_the_resume_is_exact(kitti_object_root, tmp_path, sig, workers):
    # QA (session 26): an interrupt saved nothing, up to --checkpoint-every steps or an epoch lost (all of
    # them before the first checkpoint, after which --resume was refused); sent to the process group (as a
    # terminal, `timeout` or a scheduler do) it killed the loader workers: a traceback, nothing saved.
    # Six frames, three steps an epoch: step 10 lies inside an epoch, whose end was the only other save.
    import signal
    import time

    split = _split(tmp_path, [f"{i:06d}" for i in range(6)])
    out = tmp_path / "cut"
    code = INTERRUPTED_RUN.format(
        tests=str(Path(__file__).parent), root=str(kitti_object_root), split=str(split), out=str(out), workers=workers
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and '"step": 10,' not in (
        (out / "log.jsonl").read_text() if (out / "log.jsonl").is_file() else ""
    ):
        time.sleep(0.05)
    os.killpg(proc.pid, getattr(signal, sig))  # the whole group: the training process and its loader workers
    assert proc.wait(timeout=60) == {"SIGINT": 130, "SIGTERM": 143}[sig]  # the signal recorded for the exit code
    saved = torch.load(out / "last.pt", weights_only=True)["step"]
    assert saved >= 10  # none of the steps taken before the signal is lost
    data = TrainData(kitti_object_root, train_list=split)
    n = saved + 3
    cfg = TrainConfig(epochs=1000, batch_size=2, seed=5, checkpoint_every_steps=1000, max_steps=n, workers=workers)
    assert train(data, out, TINY_MODEL, TINY_INPUT, cfg, resume=True, threads=1, progress=False).steps == n
    train(data, tmp_path / "whole", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    wa = torch.load(tmp_path / "whole" / "weights.pt", weights_only=True)["model"]
    wb = torch.load(out / "weights.pt", weights_only=True)["model"]
    for k in wa:
        assert torch.allclose(wa[k].float(), wb[k].float(), atol=1e-6), k
    # torch's shutdown of the loader workers still ends them (a worker that ignored SIGTERM outlived the run and
    # held this test process at its exit)
    import gc
    import multiprocessing

    gc.collect()
    deadline = time.time() + 20
    while multiprocessing.active_children() and time.time() < deadline:
        time.sleep(0.1)
    assert not multiprocessing.active_children()
    # a fresh run refuses a folder with an earlier run's logs and no checkpoint (it appended to them)
    (tmp_path / "logs_only").mkdir()
    (tmp_path / "logs_only" / "log.jsonl").write_text('{"step": 1}\n')
    with pytest.raises(InputError, match="logs of an earlier training run"):
        train(data, tmp_path / "logs_only", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)


def test_a_resume_logs_each_step_once(kitti_object_root, tmp_path):
    # QA (session 26): a run killed after logging past its checkpoint logged those steps twice on resume
    data = TrainData(kitti_object_root, train_list=_split(tmp_path, ["000000", "000001", "000002", "000003"]))
    cut = TrainConfig(epochs=20, batch_size=2, seed=5, max_steps=10)
    train(data, tmp_path / "r", TINY_MODEL, TINY_INPUT, cut, threads=1, progress=False)
    with open(tmp_path / "r" / "log.jsonl", "a") as f:  # steps logged after the checkpoint, then a torn line
        f.write('{"step": 15, "loss": 1.0}\n{"step": 2')
    full = TrainConfig(epochs=20, batch_size=2, seed=5, max_steps=20)
    r = train(data, tmp_path / "r", TINY_MODEL, TINY_INPUT, full, resume=True, threads=1, progress=False)
    steps = [json.loads(line)["step"] for line in (tmp_path / "r" / "log.jsonl").read_text().splitlines()]
    assert steps == [1, 10, 20]
    assert (r.steps, r.steps_this_run) == (20, 10)  # the command line says both (it gave the total as this run's)


def test_validation_hook_gets_labels_and_orientation_stats(kitti_object_root, tmp_path):
    data = TrainData(kitti_object_root, val_root=kitti_object_root, train_list=_split(tmp_path, ["000000", "000001"]))
    calls = []

    def evaluate(gt, det):
        calls.append((gt, det))
        return {"n_det_files": len(list(Path(det).glob("*.txt"))), "n_gt_files": len(list(Path(gt).glob("*.txt")))}

    tc = TrainConfig(epochs=1, batch_size=2, max_steps=1)
    # an earlier validation's frames in the folders are not scored with these (QA, session 26: a
    # bench/detector_accuracy.py --out reused for another root scored the first root's frames too)
    for epoch in ("epoch_000", "epoch_001"):
        for sub in ("det", "gt"):
            (tmp_path / "v" / "val" / epoch / sub).mkdir(parents=True)
            (tmp_path / "v" / "val" / epoch / sub / "999999.txt").write_text("")
    r = train(data, tmp_path / "v", TINY_MODEL, TINY_INPUT, tc, evaluate=evaluate, threads=1, progress=False)
    assert len(calls) == 1
    n_frames = len(list((kitti_object_root / "calib").glob("*.txt")))  # frames with a calib
    assert r.last_metrics["n_det_files"] == r.last_metrics["n_gt_files"] == n_frames
    assert r.last_metrics["orientation"]["cars"] > 10
    model, _, _ = load_weights(tmp_path / "v" / "weights.pt")
    assert model.cfg == TINY_MODEL


def test_validation_scores_each_orientation_head_against_the_labels(kitti_object_root, tmp_path, monkeypatch):
    """validate's orientation statistics, with a detector that reads every Car at its label, alpha off by known
    angles and the depth by 5 %: the untrained net of the test above matches no car (every median None), so a
    wrong angle there (``rotation_y`` for ``alpha``) passed (a review, session 34)."""
    import numpy as np

    import detector.train as train_module
    from detector.dataset import KittiDetectionDataset

    class Reads:
        def __init__(self, *args):
            pass

        def detect_with_arrays(self, image, intr, t_cam, score_threshold):
            cars = [lab for lab in frames[id(image)] if lab.type == "Car"]
            loc = np.array([np.asarray(lab.location) + t_cam for lab in cars]).reshape(-1, 3) * [1.0, 1.0, 1.05]
            alpha = np.array([lab.alpha for lab in cars])
            arrays = {
                "class_id": np.zeros(len(cars), int),  # Car
                "heat_score": np.ones(len(cars)),
                "location_m": loc,
                "alpha_sincos_rad": alpha + np.radians(10.0),
                "alpha_multibin_rad": alpha - np.radians(20.0),
            }
            return [], arrays

    dataset = KittiDetectionDataset(kitti_object_root, TINY_MODEL, TINY_INPUT)
    frames = {}
    real_load = dataset.load

    def load(i):
        image, intr, t_cam, labels = real_load(i)
        frames[id(image)] = labels
        return image, intr, t_cam, labels

    monkeypatch.setattr(dataset, "load", load)
    monkeypatch.setattr(train_module, "Detector", Reads)
    assert TINY_MODEL.classes.index("Car") == 0
    m = train_module.validate(CenterNet3D(TINY_MODEL), TINY_INPUT, dataset, tmp_path / "val", None, progress=False)
    o = m["orientation"]
    assert o["cars"] > 10 and o["matched"] == o["cars"]
    assert o["sincos_median_err_deg"] == pytest.approx(10.0, abs=1e-6)
    assert o["multibin_median_err_deg"] == pytest.approx(20.0, abs=1e-6)
    assert o["sincos_within_30deg"] == o["multibin_within_30deg"] == 1.0
    assert o["depth_median_rel_err"] == pytest.approx(0.05, rel=1e-6)


def test_torchrun_two_gloo_processes_split_the_batch_and_stay_in_sync(kitti_object_root, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO), OMP_NUM_THREADS="1")
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517"]
    cmd += [str(REPO / "tests" / "detector" / "ddp_worker.py"), str(kitti_object_root), str(out)]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert res.returncode == 0, res.stderr[-3000:]
    r0, r1 = (torch.load(out / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["seen"] == r1["seen"] == [2, 2]  # a global batch of 4 split over 2 processes, 2 steps
    # Parameters stay identical (DDP averages the gradients); BN running statistics are each rank's own
    # between the buffer broadcasts, and rank 0's are the ones saved.
    params = [k for k in r0["state"] if not k.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    assert len(params) > 20
    for k in params:
        assert torch.equal(r0["state"][k], r1["state"][k]), k
    saved = torch.load(out / "weights.pt", weights_only=True)["model"]
    assert all(torch.equal(saved[k], v) for k, v in r0["state"].items())


def test_resume_with_another_model_configuration_names_the_difference(kitti_object_root, tmp_path):
    data = TrainData(kitti_object_root, train_list=_split(tmp_path, ["000000", "000001"]))
    tc = TrainConfig(epochs=1, batch_size=2, max_steps=1, checkpoint_every_steps=1)
    train(data, tmp_path / "r", TINY_MODEL, TINY_INPUT, tc, threads=1, progress=False)
    other = dataclasses.replace(TINY_MODEL, depth_uncertainty=False)
    with pytest.raises(DetectorError, match="depth_uncertainty True in the checkpoint, False now"):
        train(data, tmp_path / "r", other, TINY_INPUT, tc, resume=True, threads=1, progress=False)


def test_bad_training_setups_are_input_errors_before_any_output(kitti_object_root, tmp_path):
    from geomono.errors import InputError

    two = TrainData(kitti_object_root, train_list=_split(tmp_path, ["000000", "000001"]))
    # more frames a batch than frames: every batch was dropped and the loop never ended
    with pytest.raises(InputError, match="--batch-size 8 is more than the 2 training frames"):
        train(two, tmp_path / "big", TINY_MODEL, TINY_INPUT, TrainConfig(batch_size=8), threads=1, progress=False)
    assert not (tmp_path / "big").exists()
    # a label folder that is not there: it trained on frames without objects
    with pytest.raises(InputError, match="no such label folder"):
        nolabel = TrainData(kitti_object_root, train_list=two.train_list, label_dir="nope")
        train(nolabel, tmp_path / "nolab", TINY_MODEL, TINY_INPUT, TrainConfig(batch_size=2), progress=False)
    # a second run into the first's folder without --resume: it mixed the two runs' logs
    cfg = TrainConfig(epochs=1, batch_size=2, max_steps=1)
    train(two, tmp_path / "run", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    with pytest.raises(InputError, match="holds a training run"):
        train(two, tmp_path / "run", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 1


def test_a_trained_object_of_no_size_and_a_calib_not_of_its_image_name_their_file(kitti_object_root, tmp_path):
    # QA (session 29): a Car of height 0 made the loss infinite at step 1 ("training diverged", a lower --lr
    # advised), and a P2 of zeros stopped the training with "K[2, 2] is zero", no file named
    import shutil

    from geomono.errors import CalibFormatError, LabelFormatError

    root = tmp_path / "root"
    for sub in ("image_2", "label_2", "calib"):
        shutil.copytree(kitti_object_root / sub, root / sub, ignore=shutil.ignore_patterns("00001[0-9]*"))
    lines = (root / "label_2" / "000001.txt").read_text().splitlines()
    car = next(k for k, line in enumerate(lines) if line.startswith("Car"))
    fields = lines[car].split()
    fields[8] = "0"  # h
    lines[car] = " ".join(fields)
    (root / "label_2" / "000001.txt").write_text("\n".join(lines) + "\n")
    data = TrainData(root, train_list=_split(tmp_path, ["000000", "000001"]))
    cfg = TrainConfig(epochs=1, batch_size=2, max_steps=1)
    with pytest.raises(LabelFormatError, match=rf"000001.txt: object {car + 1} \(Car\) has dimensions h=0 "):
        train(data, tmp_path / "a", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    assert not (tmp_path / "a").exists()
    shutil.copy(kitti_object_root / "label_2" / "000001.txt", root / "label_2" / "000001.txt")
    (root / "calib" / "000001.txt").write_text("P2: " + " ".join(["0"] * 12) + "\n")
    with pytest.raises(CalibFormatError, match=r"000001.txt:1: intrinsics"):
        train(data, tmp_path / "b", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    # a calib with lens distortion, or made at another size (geomono intrinsics writes both): trained as it was
    good = (kitti_object_root / "calib" / "000001.txt").read_text()
    for extra, message in (("D: -0.2 0.05 0 0 0", "a D: line"), ("image_size: 640 360", "calibrated for 640x360")):
        (root / "calib" / "000001.txt").write_text(good + extra + "\n")
        with pytest.raises((InputError, CalibFormatError), match=message):
            train(data, tmp_path / "c", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)


def test_resume_refuses_another_input_or_optimiser_setting_and_init(kitti_object_root, tmp_path):
    data = TrainData(kitti_object_root, train_list=_split(tmp_path, ["000000", "000001"]))
    cfg = TrainConfig(epochs=1, batch_size=2, max_steps=1, lr=1e-3)
    train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    wider = dataclasses.replace(TINY_INPUT, input_width_px=256)
    with pytest.raises(DetectorError, match="another input configuration .*input_width_px 128 in the checkpoint, 256"):
        train(data, tmp_path / "run", TINY_MODEL, wider, cfg, resume=True, threads=1, progress=False)
    faster = dataclasses.replace(cfg, lr=0.5, max_steps=2)
    with pytest.raises(DetectorError, match="another training configuration .*lr 0.001 in the checkpoint, 0.5 now"):
        train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, faster, resume=True, threads=1, progress=False)
    from geomono.errors import InputError

    with pytest.raises(InputError, match="--init starts a new run and --resume continues one"):
        train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, cfg, resume=True, init_weights="x.pt", progress=False)
    longer = dataclasses.replace(cfg, epochs=2, max_steps=2)  # more steps: an allowed continuation
    assert (
        train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, longer, resume=True, threads=1, progress=False).steps == 2
    )


def test_a_ctrl_c_during_validation_keeps_that_epochs_metrics_line_after_a_resume(kitti_object_root, tmp_path):
    data = TrainData(kitti_object_root, val_root=kitti_object_root, train_list=_split(tmp_path, ["000000", "000001"]))
    calls = []

    def evaluate(gt, det):
        calls.append(1)
        if len(calls) == 2:  # the second epoch's validation is interrupted
            raise KeyboardInterrupt
        return {"n": len(calls)}

    tc = TrainConfig(epochs=3, batch_size=2, checkpoint_every_steps=1)
    with pytest.raises(KeyboardInterrupt):
        train(data, tmp_path / "v", TINY_MODEL, TINY_INPUT, tc, evaluate=evaluate, threads=1, progress=False)
    train(data, tmp_path / "v", TINY_MODEL, TINY_INPUT, tc, resume=True, evaluate=evaluate, threads=1, progress=False)
    import json

    lines = [json.loads(line) for line in (tmp_path / "v" / "metrics.jsonl").read_text().splitlines()]
    assert [m["epoch"] for m in lines] == [1, 2, 3]
    # the last epoch's validation interrupted: the resume validates it once, as that epoch, and trains no more
    calls.clear()
    tc2 = TrainConfig(epochs=2, batch_size=2, checkpoint_every_steps=1)
    with pytest.raises(KeyboardInterrupt):
        train(data, tmp_path / "w", TINY_MODEL, TINY_INPUT, tc2, evaluate=evaluate, threads=1, progress=False)
    done = train(data, tmp_path / "w", TINY_MODEL, TINY_INPUT, tc2, resume=True, evaluate=evaluate, progress=False)
    lines = [json.loads(line) for line in (tmp_path / "w" / "metrics.jsonl").read_text().splitlines()]
    assert [(m["epoch"], m["step"]) for m in lines] == [(1, 1), (2, 2)] and (done.epochs, done.steps) == (2, 2)
    # a finished run resumed: nothing to train, its last validation is the one logged (QA, session 29: it was run
    # and logged again, two lines of step 2)
    calls.clear()
    again = train(data, tmp_path / "w", TINY_MODEL, TINY_INPUT, tc2, resume=True, evaluate=evaluate, progress=False)
    lines = [json.loads(line) for line in (tmp_path / "w" / "metrics.jsonl").read_text().splitlines()]
    assert [(m["epoch"], m["step"]) for m in lines] == [(1, 1), (2, 2)] and not calls
    assert again.last_metrics == lines[-1]


def test_a_diverging_run_stops_with_one_error_and_nan_weights_are_refused(kitti_object_root, tmp_path, monkeypatch):
    # --lr 1e9 trained to NaN weights, exited 0, and detect then wrote empty label files without a word
    data = TrainData(kitti_object_root, train_list=_split(tmp_path, ["000000", "000001"]))
    cfg = TrainConfig(epochs=4, batch_size=2, max_steps=4, lr=1e9, checkpoint_every_steps=1)
    with pytest.raises(DetectorError, match="training diverged at step .*a lower --lr"):
        train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    # at step 1 no checkpoint exists to point to (QA, session 29: it named a last.pt that was not there)
    import detector.train as train_module

    def infinite(*args, **kwargs):
        total, parts = real(*args, **kwargs)
        return total * float("inf"), parts

    real = train_module.detection_loss
    monkeypatch.setattr(train_module, "detection_loss", infinite)
    with pytest.raises(DetectorError, match="step 1: the loss is inf; no checkpoint was saved before it"):
        train(data, tmp_path / "run1", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    monkeypatch.undo()
    ok = TrainConfig(epochs=1, batch_size=2, max_steps=1, lr=1e-3)
    train(data, tmp_path / "good", TINY_MODEL, TINY_INPUT, ok, threads=1, progress=False)
    ckpt = torch.load(tmp_path / "good" / "weights.pt", weights_only=True)
    first = next(k for k, v in ckpt["model"].items() if v.is_floating_point())
    ckpt["model"][first] = torch.full_like(ckpt["model"][first], float("nan"))
    torch.save(ckpt, tmp_path / "nan.pt")
    with pytest.raises(DetectorError, match="not finite .*a diverged run"):
        load_weights(tmp_path / "nan.pt")


def test_a_resume_refuses_a_damaged_checkpoint_and_other_training_data(tmp_path):
    # a torn or foreign last.pt was a 20-line traceback; another --data or --label-dir was resumed without a word
    from geomono.synth import SynthConfig, write_dataset

    root = tmp_path / "synth"
    write_dataset(root, 2, seed=3, cfg=SynthConfig(effects=False), preview=False)
    data = TrainData(root)
    cfg = TrainConfig(epochs=1, batch_size=2, max_steps=1, lr=1e-3)
    train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    more = dataclasses.replace(cfg, epochs=2, max_steps=2)
    other = dataclasses.replace(data, label_dir="label_level")
    with pytest.raises(DetectorError, match="other training data .*label_dir 'label_2' in the checkpoint"):
        train(other, tmp_path / "run", TINY_MODEL, TINY_INPUT, more, resume=True, threads=1, progress=False)
    # the same root with a frame added (QA, session 29: only the paths were compared, and a rewritten list file
    # or a grown root resumed without a word, its schedule changed)
    write_dataset(tmp_path / "three", 3, seed=3, cfg=SynthConfig(effects=False), preview=False)
    for sub in ("image_2", "label_2", "calib"):
        (root / sub / "000002.png" if sub == "image_2" else root / sub / "000002.txt").write_bytes(
            (tmp_path / "three" / sub / ("000002.png" if sub == "image_2" else "000002.txt")).read_bytes()
        )
    with pytest.raises(DetectorError, match="other training data .*frames '2 frames, sha256 .* in the checkpoint"):
        train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, more, resume=True, threads=1, progress=False)
    for sub in ("image_2", "label_2", "calib"):
        next((root / sub).glob("000002.*")).unlink()
    # a checkpoint of an older geomono, which recorded no frames, still resumes
    ckpt = torch.load(tmp_path / "run" / "last.pt", weights_only=True)
    del ckpt["data"]["frames"]
    torch.save(ckpt, tmp_path / "run" / "last.pt")
    assert (
        train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, more, resume=True, threads=1, progress=False).steps == 2
    )
    last = tmp_path / "run" / "last.pt"
    for damage in (last.read_bytes()[: last.stat().st_size // 3], b"", (tmp_path / "run" / "weights.pt").read_bytes()):
        last.write_bytes(damage)
        with pytest.raises(DetectorError, match="cannot resume, not a readable training checkpoint"):
            train(data, tmp_path / "run", TINY_MODEL, TINY_INPUT, more, resume=True, threads=1, progress=False)


def test_an_error_in_a_loader_worker_is_its_own_line(tmp_path):
    # with --workers 1 a corrupt training image gave torch's whole worker traceback as the error line
    from geomono.errors import ImageReadError
    from geomono.synth import SynthConfig, write_dataset

    root = tmp_path / "synth"
    write_dataset(root, 2, seed=3, cfg=SynthConfig(effects=False), preview=False)
    for png in (root / "image_2").glob("*.png"):
        png.write_bytes(png.read_bytes()[:100])
    cfg = TrainConfig(epochs=1, batch_size=2, max_steps=1, lr=1e-3, workers=1)
    with pytest.raises(ImageReadError) as err:
        train(TrainData(root), tmp_path / "o", TINY_MODEL, TINY_INPUT, cfg, threads=1, progress=False)
    assert "Traceback" not in str(err.value) and len(str(err.value).splitlines()) == 1
    assert "cannot decode image" in str(err.value)
    assert str(err.value).startswith(str(root))  # not "geomono.errors.ImageReadError: ..." (QA, session 26)
    # the worker torch shut down is gone (one that ignored SIGTERM outlived the error and hung pytest's exit)
    import gc
    import multiprocessing
    import time

    del err
    gc.collect()
    deadline = time.time() + 20
    while multiprocessing.active_children() and time.time() < deadline:
        time.sleep(0.1)
    assert not multiprocessing.active_children()


def test_a_validation_frame_the_detector_cannot_take_stops_the_run_before_its_first_step(kitti_object_root, tmp_path):
    # a tall image in --val-data had stopped training at its first validation, an epoch in; now before any step
    import cv2
    import numpy as np
    from conftest import copy_kitti_frames

    val = copy_kitti_frames(kitti_object_root, tmp_path / "val", ["000000", "000001"])
    tall = np.full((1300, 300, 3), 90, np.uint8)  # more than 4 widths tall
    cv2.imwrite(str(val / "image_2" / "000001.png"), tall)
    data = TrainData(kitti_object_root, val_root=val, train_list=_split(tmp_path, ["000000", "000001"]))
    tc = TrainConfig(epochs=1, batch_size=2, max_steps=1)
    with pytest.raises(InputError, match=r"000001\.png: a 300x1300 px image is more than 4 times as tall"):
        train(data, tmp_path / "t", TINY_MODEL, TINY_INPUT, tc, threads=1, progress=False)
    assert not (tmp_path / "t" / "last.pt").exists()  # no step was taken
