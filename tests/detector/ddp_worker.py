"""Run under ``torchrun --nproc_per_node 2``: a tiny training; each rank saves its final weights and batch sizes."""

import os
import sys
from pathlib import Path

import torch

import detector.train as T
from detector.config import TrainConfig
from tests.detector.test_train import TINY_INPUT, TINY_MODEL

root, out = Path(sys.argv[1]), Path(sys.argv[2])
seen = []
_loss = T.detection_loss


def counting_loss(outputs, batch, *args):
    seen.append(int(batch["image"].shape[0]))
    return _loss(outputs, batch, *args)


T.detection_loss = counting_loss
r = T.train(
    T.TrainData(root),
    out,
    TINY_MODEL,
    TINY_INPUT,
    TrainConfig(epochs=1, batch_size=4, max_steps=2),
    threads=1,
    progress=False,
)
rank = os.environ["RANK"]
torch.save({"state": r.model.state_dict(), "seen": seen}, out / f"rank{rank}.pt")
