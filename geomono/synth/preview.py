"""A contact sheet of generated frames with their labels, for a quick look (``preview.png``).

Green: the ``label_2`` 3D boxes projected by ``P2``; red: 2D boxes; yellow: ``DontCare``; cyan: the
horizon of the frame's attitude (``CONVENTIONS.md``).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from geomono.boxes import object_corners
from geomono.images import write_png
from geomono.rotation import horizon_from_angles

_EDGES = ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7))


def draw_frame(image: np.ndarray, labels: list, P2: np.ndarray, pitch_rad: float, roll_rad: float) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with the labels and the horizon drawn."""
    out = image.copy()
    H, W = out.shape[:2]
    line = horizon_from_angles(pitch_rad, roll_rad, P2[:, :3])
    if abs(line[1]) > 1e-9:
        v0, v1 = -(line[2]) / line[1], -(line[0] * (W - 1) + line[2]) / line[1]
        cv2.line(out, (0, int(round(v0))), (W - 1, int(round(v1))), (255, 255, 0), 1, cv2.LINE_AA)
    for o in labels:
        l, t, r, b = (int(round(v)) for v in o.bbox)
        if o.type == "DontCare":
            cv2.rectangle(out, (l, t), (r, b), (0, 220, 255), 1)
            continue
        cv2.rectangle(out, (l, t), (r, b), (0, 0, 255), 1)
        c = object_corners(o)
        if c[:, 2].min() < 0.5:
            continue
        uv = (P2 @ np.c_[c, np.ones(8)].T).T
        uv = uv[:, :2] / uv[:, 2:]
        for a, e in _EDGES:
            p, q = uv[a], uv[e]
            if np.all(np.abs(np.r_[p, q]) < 1e5):
                cv2.line(out, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), (0, 255, 0), 1, cv2.LINE_AA)
    return out


def write_preview(path: str | Path, frames: list, P2: np.ndarray, max_width: int = 1242) -> None:
    """Stack up to four frames (with labels) into one PNG."""
    tiles = [draw_frame(f.image, f.labels_cam, P2, f.pitch_rad, f.roll_rad) for f in frames[:4]]
    if not tiles:
        return
    sheet = np.vstack(tiles)
    if sheet.shape[1] > max_width:
        s = max_width / sheet.shape[1]
        sheet = cv2.resize(sheet, (max_width, int(math.ceil(sheet.shape[0] * s))), interpolation=cv2.INTER_AREA)
    write_png(path, sheet)  # whole or not at all; a failed write is an error (it was ignored)
