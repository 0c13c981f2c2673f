"""The overlay frame of ``geomono run``: raw and smoothed horizon, forward vanishing point, text.

Everything is drawn from the frame's ``frames.jsonl`` record (and ``K``), so a resumed run redraws
the overlay of the frames it already had. 3D boxes and a bird's-eye inset come from
``geomono.draw`` (projected 3D boxes and a bird's-eye inset).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from geomono.camera import Intrinsics
from geomono.rotation import horizon_from_angles, normalize_line

RAW_COLOUR = (0, 165, 255)  # orange (BGR): single-frame horizon
SMOOTH_COLOUR = (80, 220, 60)  # green: Kalman-smoothed horizon
VP_COLOUR = (255, 80, 255)
TEXT_COLOUR = (255, 255, 255)


def _line_endpoints(line: np.ndarray, width: int, height: int) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """Two far-apart pixels of a line ``l @ [u, v, 1] = 0`` across the image, or None for a vertical line."""
    a, b, c = normalize_line(np.asarray(line, np.float64))
    if abs(b) < 1e-9:
        return None
    v0, v1 = -c / b, -(a * (width - 1) + c) / b
    lim = 10.0 * (width + height)
    if not (math.isfinite(v0) and math.isfinite(v1)) or max(abs(v0), abs(v1)) > lim:
        return None
    return (0, int(round(v0))), (width - 1, int(round(v1)))


def _fmt(value: float | None, digits: int = 2) -> str:
    return "  --" if value is None else f"{value:+.{digits}f}"


def draw_overlay(
    image_bgr: np.ndarray,
    record: dict,
    intr: Intrinsics,
    objects: list | None = None,
    note: str | None = None,
    cam_offset_m: np.ndarray | None = None,
) -> np.ndarray:
    """Draw one frame's overlay on a copy of the image.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR, the frame the record was measured on (after undistortion).
    record : a ``frames.jsonl`` record: ``horizon_raw`` (single-frame line, px), ``vp_forward_raw`` (px),
        ``pitch_raw_deg``/``roll_raw_deg``, smoothed ``pitch_deg``/``roll_deg``, ``index``, ``t_s``,
        ``kalman_status``.
    intr : intrinsics of ``image_bgr``.
    objects : KittiObject list in this image's camera frame, or None.
    note : an extra line of text (e.g. that the intrinsics are assumed).
    cam_offset_m : (3,) added to the objects' corners before projecting (KITTI's camera-2 offset from the labels'
        frame, :func:`geomono.draw.draw_box3d`), or None.

    Returns
    -------
    (H, W, 3) uint8 BGR.
    """
    out = image_bgr.copy()
    h, w = out.shape[:2]
    thick = max(1, round(min(w / 640, h / 360)))  # text and lines scale with the smaller side
    # the single-frame horizon (records written before it was called horizon_raw: from the raw angles)
    raw_line = record.get("horizon_raw")
    if raw_line is None and record.get("pitch_raw_deg") is not None and record.get("roll_raw_deg") is not None:
        raw_line = horizon_from_angles(
            math.radians(record["pitch_raw_deg"]), math.radians(record["roll_raw_deg"]), intr.K
        )
    if raw_line is not None:
        ends = _line_endpoints(np.asarray(raw_line), w, h)
        if ends:
            cv2.line(out, *ends, RAW_COLOUR, thick, cv2.LINE_AA)
    if record.get("pitch_deg") is not None and record.get("roll_deg") is not None:
        line = horizon_from_angles(math.radians(record["pitch_deg"]), math.radians(record["roll_deg"]), intr.K)
        ends = _line_endpoints(line, w, h)
        if ends:
            cv2.line(out, *ends, SMOOTH_COLOUR, 2 * thick, cv2.LINE_AA)
    vp = record.get("vp_forward_raw", record.get("vp_forward"))  # the single frame's, beside its horizon
    if vp is not None and all(math.isfinite(x) for x in vp) and -w < vp[0] < 2 * w and -h < vp[1] < 2 * h:
        centre = (int(round(vp[0])), int(round(vp[1])))
        cv2.circle(out, centre, 6 * thick, VP_COLOUR, thick, cv2.LINE_AA)
        cv2.drawMarker(out, centre, VP_COLOUR, cv2.MARKER_CROSS, 10 * thick, thick)
    if objects:
        _draw_objects(out, objects, intr, cam_offset_m)
    lines = [
        f"#{record.get('index', '?')}  t={record.get('t_s', 0.0):.2f} s  kalman: {record.get('kalman_status', '-')}",
        f"pitch {_fmt(record.get('pitch_deg'))} deg (raw {_fmt(record.get('pitch_raw_deg'))})",
        f"roll  {_fmt(record.get('roll_deg'))} deg (raw {_fmt(record.get('roll_raw_deg'))})",
    ]
    if not record.get("valid", False) and record.get("reason"):
        lines.append(f"no estimate: {record['reason']}"[:60])
    if note:
        lines.append(note)
    scale = 0.45 * thick
    step = int(18 * thick)
    box_h = step * len(lines) + 8
    cv2.rectangle(out, (0, 0), (int(330 * thick), box_h), (0, 0, 0), -1)
    for k, text in enumerate(lines):
        cv2.putText(out, text, (6, step * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, TEXT_COLOUR, 1, cv2.LINE_AA)
    legend_y = h - 8
    cv2.putText(out, "smoothed", (6, legend_y), cv2.FONT_HERSHEY_SIMPLEX, scale, SMOOTH_COLOUR, 1, cv2.LINE_AA)
    cv2.putText(
        out, "single frame", (int(90 * thick), legend_y), cv2.FONT_HERSHEY_SIMPLEX, scale, RAW_COLOUR, 1, cv2.LINE_AA
    )
    return out


def _draw_objects(out: np.ndarray, objects: list, intr: Intrinsics, cam_offset_m=None) -> None:
    """Projected 3D boxes and a bird's-eye inset (top right) of the frame's detections, in place."""
    from geomono.draw import bev_image, draw_box3d

    for obj in objects:
        if obj.type == "DontCare" or not draw_box3d(out, obj, intr, cam_offset_m=cam_offset_m):
            x0, y0, x1, y1 = (int(round(v)) for v in obj.bbox)  # a box reaching behind the camera: 2D only
            cv2.rectangle(out, (x0, y0), (x1, y1), (0, 255, 255), 1)
    h, w = out.shape[:2]
    bev = bev_image([(objects, None)], x_range_m=(-20.0, 20.0), z_range_m=(0.0, 60.0), px_per_m=4.0)
    inset_h = max(16, min(h // 2, bev.shape[0]))
    inset_w = max(8, int(round(bev.shape[1] * inset_h / bev.shape[0])))
    if inset_w < w // 2 and inset_h <= h:  # no inset in a frame too small for one
        out[:inset_h, w - inset_w :] = cv2.resize(bev, (inset_w, inset_h), interpolation=cv2.INTER_AREA)
