"""KITTI 3D object evaluation (2D, BEV, 3D AP and AOS at R40 and R11), scored as the official devkit.

Semantics are those of ``cpp/evaluate_object.cpp`` of the KITTI object devkit (Geiger, Lenz, Urtasun;
functions ``cleanData``, ``computeStatistics``, ``getThresholds``, ``eval_class``), read together with
its widely used Python port (``kitti_object_eval_python`` by traveller59, shipped in OpenPCDet as
``kitti_object_eval_python/eval.py``: ``clean_data``, ``compute_statistics_jit``, ``get_thresholds``,
``fused_compute_statistics``, ``get_mAP_R40``). The rules, per class and difficulty:

- Difficulties (devkit ``MIN_HEIGHT``, ``MAX_OCCLUSION``, ``MAX_TRUNCATION``): easy / moderate / hard
  = box height > 40 / 25 / 25 px, occlusion <= 0 / 1 / 2, truncation <= 0.15 / 0.3 / 0.5. Ground truth
  outside the difficulty is *ignored* (neither a hit nor a miss), as is the neighbouring class (``Van``
  for ``Car``, ``Person_sitting`` for ``Pedestrian``). Class names compare case-insensitively.
- Detections lower than the minimum height (``|bottom - top| < 40 / 25 / 25`` px), *of any class*, are
  ignored: they may absorb a ground truth (which then counts neither way) but are never false positives.
- Unmatched detections that overlap a ``DontCare`` region by more than the IoU threshold (intersection
  over the detection's own area, with the metric's overlap function) are not false positives.
- Matching (second pass, per score threshold ``t``): ground truth in file order; each takes, among the
  still unassigned detections with score >= ``t`` and overlap > IoU threshold, the valid one with the
  largest overlap, else an ignored (too small) one. The first pass, which collects the scores of true
  positives, takes the highest-scoring candidate instead and no threshold.
- Score thresholds: the true-positive scores sampled at ``N`` recall steps by ``getThresholds`` (``N = 41``
  for R40, ``11`` for R11, as the devkit before and after its 2019 change to 41 points); precision and
  orientation similarity at each threshold, then interpolated (maximum over all higher recalls).
  R40 = mean of points 1..40 (recall 0 excluded; Simonelli et al., "Disentangling Monocular 3D Object
  Detection", ICCV 2019), R11 = mean of the 11 points, both in percent.
- AOS: orientation similarity ``(1 + cos(alpha_gt - alpha_det)) / 2`` summed over true positives and
  divided by ``tp + fp`` (Geiger et al., CVPR 2012), on the 2D matching; not computed (NaN) when any
  detection has ``alpha == -10`` (devkit ``loadDetections``).
- Differences from the C++ devkit: a class with ground truth but no detection is scored (0), as in the
  Python port, and so are BEV and 3D for detections without a location (``loadDetections`` leaves them out);
  a class with detections but no counted ground truth is left out (the devkit writes 0); a ground-truth
  frame without a detection file counts as one with no detections (the devkit stops); a box with
  left > right or top > bottom is an error (the devkit reads it); a threshold where no detection counts
  (tp + fp = 0, which needs an ignored box to take the only true positive and a DontCare region to hide the
  rest) has precision 0 (the devkit divides 0 by 0). DontCare regions ignore detections by each metric's own
  overlap, as the C++ devkit does (the Python port excuses detections by DontCare only in the 2D metric; the
  two agree on KITTI's DontCare rows, whose 3D box lies at -1000 m).

How it is fast: the matching decomposes into connected components of the bipartite graph "ground
truth -- detection with overlap above the threshold". A component with a single ground truth (nearly
all of them) has a closed-form outcome for every threshold at once (running best overlap over the
detections in descending score order), accumulated with sorts and cumulative sums; the rare components
with several ground-truth boxes competing for detections are run through a literal transcription of
the devkit's loops.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from geomono.errors import EvalError, InputError, LabelFormatError, read_text
from geomono.kitti import LABEL_FIELD_LIMIT, KittiObject, read_labels
from geomono.metrics.iou import iou_2d_pairs, iou_bev_3d_pairs

# ------------------------------------------------------------------------------------- devkit constants
CLASSES = ("Car", "Pedestrian", "Cyclist")
DIFFICULTIES = ("easy", "moderate", "hard")
METRICS = ("2d", "bev", "3d")
MIN_HEIGHT_PX = (40, 25, 25)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
NEIGHBOUR_CLASS = {"car": "van", "pedestrian": "person_sitting"}
# (2d, bev, 3d) IoU thresholds: the devkit's MIN_OVERLAP (strict) and the loose set that the Python
# port reports beside it (``get_official_eval_result``: overlap_0_5).
STRICT_IOU = {"Car": (0.7, 0.7, 0.7), "Pedestrian": (0.5, 0.5, 0.5), "Cyclist": (0.5, 0.5, 0.5)}
LOOSE_IOU = {"Car": (0.7, 0.5, 0.5), "Pedestrian": (0.5, 0.25, 0.25), "Cyclist": (0.5, 0.25, 0.25)}
INVALID_ALPHA = -10.0
_NO_DETECTION = -10000000.0  # the devkit's NO_DETECTION (computeStatistics): no score at or below it counts


# ---------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class APValues:
    """AP of one metric, percent, ``(easy, moderate, hard)``; NaN where not computed (AOS without alpha)."""

    R40: tuple[float, float, float]
    R11: tuple[float, float, float]

    def to_dict(self) -> dict:
        """``{"R40": [e, m, h], "R11": [e, m, h]}``."""
        return {"R40": list(self.R40), "R11": list(self.R11)}


@dataclass(frozen=True)
class PRCurve:
    """Interpolated precision (and AOS) at the 41 recall steps of one class, metric and difficulty.

    ``precision``, ``aos``: (41,) float64, interpolated (the maximum over all higher recalls); ``recall``:
    (41,) the recall measured at each threshold (not interpolated, rising); entries past the last threshold
    are 0.
    """

    precision: np.ndarray
    aos: np.ndarray
    recall: np.ndarray


@dataclass(frozen=True)
class ClassAP:
    """AP of one class at one set of IoU thresholds (a row of the table, a key of the JSON)."""

    key: str
    class_name: str
    iou: tuple[float, float, float]
    ap_2d: APValues
    ap_bev: APValues
    ap_3d: APValues
    aos: APValues
    num_gt: tuple[int, int, int]
    curves: dict = field(default_factory=dict, compare=False, repr=False)

    def metric(self, name: str) -> APValues:
        """``"2d"``, ``"bev"``, ``"3d"`` or ``"aos"``."""
        return {"2d": self.ap_2d, "bev": self.ap_bev, "3d": self.ap_3d, "aos": self.aos}[name]

    def to_dict(self) -> dict:
        """The layout of ``CONTRACTS.md``: ``iou``, ``2d``, ``bev``, ``3d``, ``aos``."""
        return {
            "iou": dict(zip(METRICS, self.iou)),
            "2d": self.ap_2d.to_dict(),
            "bev": self.ap_bev.to_dict(),
            "3d": self.ap_3d.to_dict(),
            "aos": self.aos.to_dict(),
        }


@dataclass(frozen=True)
class KittiEvalResult:
    """Every row of one evaluation, in class order, strict IoU before loose."""

    rows: tuple[ClassAP, ...]
    num_frames: int
    num_gt_objects: int
    num_detections: int
    aos_computed: bool
    r11_points: int = 41

    def __getitem__(self, key: str) -> ClassAP:
        for row in self.rows:
            if row.key == key:
                return row
        raise KeyError(key)

    def keys(self) -> list[str]:
        """Row keys, e.g. ``["Car", "Car@0.5", ...]``."""
        return [row.key for row in self.rows]

    def to_dict(self) -> dict:
        """The JSON of ``geomono eval`` (``CONTRACTS.md``); AP in percent, NaN for AOS not computed."""
        return {row.key: row.to_dict() for row in self.rows}

    def format_table(self) -> str:
        """The familiar text table: one block per recall sampling, one row per class and IoU."""
        lines = []
        head_metrics = ("2D", "BEV", "3D", "AOS")
        for sampling in ("R40", "R11"):
            title = f"AP|{sampling} (%)" + (
                " [R11 from the 41-point curve]" if sampling == "R11" and self.r11_points == 41 else ""
            )
            lines.append(title)
            lines.append(f"{'class':<16}{'IoU 2d/bev/3d':<16}" + "".join(f"{m + ' E/M/H':^22}" for m in head_metrics))
            for row in self.rows:
                cells = []
                for m in ("2d", "bev", "3d", "aos"):
                    vals = getattr(row.metric(m), sampling)
                    cells.append(" ".join(f"{v:6.2f}" if math.isfinite(v) else f"{'-':>6}" for v in vals))
                iou = "/".join(f"{v:g}" for v in row.iou)
                lines.append(f"{row.key:<16}{iou:<16}" + "".join(f"{c:^22}" for c in cells))
            lines.append("")
        n_gt = ", ".join(
            f"{r.class_name} {r.num_gt[0]}/{r.num_gt[1]}/{r.num_gt[2]}" for r in self.rows if "@" not in r.key
        )
        lines.append(
            f"{self.num_frames} frames, {self.num_gt_objects} ground-truth label rows, "
            f"{self.num_detections} detections; counted ground truth E/M/H: {n_gt or 'none'}"
        )
        if not self.aos_computed:
            lines.append("AOS not computed: a detection has alpha = -10 (as the devkit)")
        return "\n".join(lines)


# -------------------------------------------------------------------------------------- data as arrays
def _rows_of(objects: Sequence[KittiObject]) -> np.ndarray:
    """``(N, 15)`` numbers of label objects in file order (truncated .. rotation_y), the score (0 if none) last."""
    rows = [
        (o.truncated, o.occluded, o.alpha, *o.bbox, *o.dimensions, *o.location, o.rotation_y, o.score or 0.0)
        for o in objects
    ]
    return np.array(rows, dtype=np.float64).reshape(-1, 15)


@dataclass
class _Objects:
    """Objects of all frames as arrays, frame after frame, file order within a frame."""

    frame: np.ndarray  # (N,) int
    type: np.ndarray  # (N,) object, lower-case
    truncated: np.ndarray
    occluded: np.ndarray
    alpha: np.ndarray
    bbox: np.ndarray  # (N, 4)
    box3d: np.ndarray  # (N, 7) x y z h w l ry
    score: np.ndarray

    @classmethod
    def build(cls, frames: Sequence[str], by_frame: Mapping[str, Sequence[KittiObject]], detections: bool) -> _Objects:
        """From label objects, frame after frame in the order of ``frames``."""
        fid, types, objects = [], [], []
        for i, name in enumerate(frames):
            for k, o in enumerate(by_frame.get(name, ())):
                if detections and o.score is None:
                    raise EvalError(f"frame {name}: detection {k + 1} has no score")
                fid.append(i)
                types.append(o.type.lower())
                objects.append(o)
        a = _rows_of(objects)
        if not np.all(np.isfinite(a)):
            raise EvalError("NaN or infinity in a label or detection")
        return cls.from_rows(np.array(fid, dtype=np.int64), types, a)

    @classmethod
    def from_rows(cls, frame: np.ndarray, types: Sequence[str], rows: np.ndarray) -> _Objects:
        """From ``(N, 15)`` label numbers in file order (truncated .. rotation_y, score) and lower-case types."""
        a = rows
        return cls(
            frame=frame,
            type=np.array(types, dtype=object).reshape(-1),
            truncated=a[:, 0],
            occluded=a[:, 1],
            alpha=a[:, 2],
            bbox=a[:, 3:7],
            box3d=a[:, [10, 11, 12, 7, 8, 9, 13]],  # x y z h w l ry
            score=a[:, 14],
        )

    def __len__(self) -> int:
        return len(self.frame)


def _same_frame_pairs(frame_a: np.ndarray, frame_b: np.ndarray, num_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """All ``(i, j)`` with ``frame_a[i] == frame_b[j]``; both inputs sorted by frame."""
    count_b = np.bincount(frame_b, minlength=num_frames)
    start_b = np.concatenate([[0], np.cumsum(count_b)[:-1]])
    reps = count_b[frame_a]
    ia = np.repeat(np.arange(len(frame_a)), reps)
    block = np.repeat(np.cumsum(reps) - reps, reps)
    ib = np.repeat(start_b[frame_a], reps) + (np.arange(int(reps.sum())) - block)
    return ia, ib


@dataclass
class _Pairs:
    """Same-frame (ground truth, detection) pairs with a positive overlap in some metric."""

    gt: np.ndarray
    det: np.ndarray
    overlap: dict  # metric -> (P,) float64


def _frame_blocks(frame_a: np.ndarray, frame_b: np.ndarray, num_frames: int, max_pairs: int = 1_000_000):
    """Split the frames into consecutive blocks of at most about ``max_pairs`` same-frame pairs (bounded memory)."""
    per_frame = np.bincount(frame_a, minlength=num_frames) * np.bincount(frame_b, minlength=num_frames)
    block = np.cumsum(per_frame) // max_pairs
    edges = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
    return list(zip(edges, np.r_[edges[1:], num_frames]))


def _pair_overlaps(gt: _Objects, det: _Objects, gt_idx: np.ndarray, det_idx: np.ndarray, num_frames: int) -> _Pairs:
    """Overlaps of every same-frame (ground truth, detection) pair that meets in 2D, BEV or 3D."""
    radius_g = 0.5 * np.hypot(gt.box3d[:, 4], gt.box3d[:, 5])
    radius_d = 0.5 * np.hypot(det.box3d[:, 4], det.box3d[:, 5])
    fa, fb = gt.frame[gt_idx], det.frame[det_idx]
    out_g, out_d, out_o = [], [], {m: [] for m in METRICS}
    for f0, f1 in _frame_blocks(fa, fb, num_frames):
        sa = gt_idx[(fa >= f0) & (fa < f1)]
        sb = det_idx[(fb >= f0) & (fb < f1)]
        ia, ib = _same_frame_pairs(gt.frame[sa], det.frame[sb], num_frames)
        g, d = sa[ia], sb[ib]
        # Cheap exact pre-test: the 2D boxes intersect, or the BEV circumscribed circles do.
        gb, db = gt.bbox, det.bbox
        meet_2d = (np.minimum(gb[g, 2], db[d, 2]) > np.maximum(gb[g, 0], db[d, 0])) & (
            np.minimum(gb[g, 3], db[d, 3]) > np.maximum(gb[g, 1], db[d, 1])
        )
        dist = np.hypot(gt.box3d[g, 0] - det.box3d[d, 0], gt.box3d[g, 2] - det.box3d[d, 2])
        near = meet_2d | (dist <= (radius_g[g] + radius_d[d]) * (1 + 1e-9) + 1e-12)
        g, d = g[near], d[near]
        o2d = iou_2d_pairs(det.bbox[d], gt.bbox[g])
        obev, o3d = iou_bev_3d_pairs(det.box3d[d], gt.box3d[g])
        keep = (o2d > 0) | (obev > 0) | (o3d > 0)
        out_g.append(g[keep])
        out_d.append(d[keep])
        for m, o in (("2d", o2d), ("bev", obev), ("3d", o3d)):
            out_o[m].append(o[keep])
    if not out_g:
        empty = np.zeros(0, dtype=np.int64)
        return _Pairs(empty, empty, {m: np.zeros(0) for m in METRICS})
    return _Pairs(np.concatenate(out_g), np.concatenate(out_d), {m: np.concatenate(v) for m, v in out_o.items()})


def _dontcare_cover(gt: _Objects, det: _Objects, det_idx: np.ndarray, num_frames: int) -> dict:
    """Per detection and metric, the largest overlap with a DontCare region over the detection's own size."""
    dc_idx = np.flatnonzero(gt.type == "dontcare")
    out = {m: np.zeros(len(det)) for m in METRICS}
    if dc_idx.size == 0 or det_idx.size == 0:
        return out
    ia, ib = _same_frame_pairs(det.frame[det_idx], gt.frame[dc_idx], num_frames)
    d, c = det_idx[ia], dc_idx[ib]
    o = {"2d": iou_2d_pairs(det.bbox[d], gt.bbox[c], criterion=0)}
    o["bev"], o["3d"] = iou_bev_3d_pairs(det.box3d[d], gt.box3d[c], criterion=0)
    for m in METRICS:
        np.maximum.at(out[m], d, o[m])
    return out


# ------------------------------------------------------------------------------------- devkit pieces
def get_thresholds(tp_scores: np.ndarray, num_gt: int, num_points: int) -> np.ndarray:
    """Scores at which precision is sampled: devkit ``getThresholds``, in the same float64 operations.

    Parameters
    ----------
    tp_scores : (K,) float64
        Scores of the true positives of the first pass.
    num_gt : int
        Ground truth counted (the recall denominator).
    num_points : int
        41 (R40) or 11 (R11).
    """
    v = np.sort(np.asarray(tp_scores, dtype=np.float64))[::-1]
    m = len(v)
    if m == 0:
        return np.zeros(0)
    n = float(num_gt)
    i = np.arange(m, dtype=np.float64)
    l_recall = (i + 1.0) / n
    r_recall = np.where(np.arange(m) < m - 1, (i + 2.0) / n, l_recall)
    out = []
    current = 0.0
    step = 1.0 / (num_points - 1.0)
    start = 0
    while start < m:
        # Skip while the right-hand recall is closer to the target than the left-hand one.
        skip = (r_recall[start:] - current) < (current - l_recall[start:])
        skip[-1] = False  # the last score is always taken
        k = start + int(np.argmin(skip))  # first index not skipped
        out.append(v[k])
        current += step
        start = k + 1
    return np.array(out)


def _count_at_or_above(scores: np.ndarray, weights: np.ndarray, thresholds: np.ndarray) -> np.ndarray:
    """``sum(weights[scores >= t])`` for each threshold ``t``."""
    if len(scores) == 0:
        return np.zeros(len(thresholds), dtype=weights.dtype if len(weights) else np.float64)
    order = np.argsort(scores, kind="stable")
    s = scores[order]
    w = weights[order]
    suffix = np.concatenate([np.cumsum(w[::-1])[::-1], np.zeros(1, dtype=w.dtype)])
    return suffix[np.searchsorted(s, thresholds, side="left")]


def _devkit_frame(gt_ig, det_ig, det_score, det_dc, edge, overlap, sim, thresh):
    """``computeStatistics`` of the devkit, literally, on one component (small lists).

    ``thresh=None`` is the first pass (``compute_fp = false``): returns the true-positive scores.
    Otherwise returns ``(tp, fp, fn, similarity_sum)``.
    """
    compute_fp = thresh is not None
    nd = len(det_ig)
    assigned = [False] * nd
    tp = fp = fn = 0
    sim_sum = 0.0
    v = []
    for i in range(len(gt_ig)):
        if gt_ig[i] == -1:
            continue
        det_idx = -1
        valid = _NO_DETECTION
        max_overlap = 0.0
        assigned_ignored = False
        for j in range(nd):
            if det_ig[j] == -1 or assigned[j] or (compute_fp and det_score[j] < thresh) or not edge[i][j]:
                continue
            o = overlap[i][j]
            if not compute_fp:
                if det_score[j] > valid:
                    det_idx, valid = j, det_score[j]
            elif (o > max_overlap or assigned_ignored) and det_ig[j] == 0:
                max_overlap, det_idx, valid, assigned_ignored = o, j, 1.0, False
            elif valid == _NO_DETECTION and det_ig[j] == 1:
                det_idx, valid, assigned_ignored = j, 1.0, True
        if valid == _NO_DETECTION and gt_ig[i] == 0:
            fn += 1
        elif valid != _NO_DETECTION and (gt_ig[i] == 1 or det_ig[det_idx] == 1):
            assigned[det_idx] = True
        elif valid != _NO_DETECTION:
            tp += 1
            v.append(det_score[det_idx])
            sim_sum += sim[i][det_idx]
            assigned[det_idx] = True
    if not compute_fp:
        return v
    for j in range(nd):
        if not (assigned[j] or det_ig[j] != 0 or det_score[j] < thresh or det_dc[j]):
            fp += 1
    return tp, fp, fn, sim_sum


@dataclass
class _Stats:
    """Totals at each score threshold."""

    tp: np.ndarray
    fp: np.ndarray
    fn: np.ndarray
    similarity: np.ndarray


def _evaluate_one(
    gt: _Objects,
    det: _Objects,
    pairs: _Pairs,
    dc_cover: np.ndarray,
    gt_ig: np.ndarray,
    det_ig: np.ndarray,
    metric: str,
    min_overlap: float,
    sampling: Sequence[int],
) -> dict:
    """Thresholds and per-threshold totals of one class, difficulty, metric and IoU threshold."""
    num_gt = int(np.sum(gt_ig == 0))
    ov_all = pairs.overlap[metric]
    sel = (ov_all > min_overlap) & (gt_ig[pairs.gt] != -1) & (det_ig[pairs.det] != -1)
    eg, ej, eo = pairs.gt[sel], pairs.det[sel], ov_all[sel]
    score = det.score
    det_dc = dc_cover > min_overlap

    # Components of the graph ground truth -- detection (edges: overlap above the threshold).
    ug, g_local = np.unique(eg, return_inverse=True)
    ud, d_local = np.unique(ej, return_inverse=True)
    if len(eg):
        graph = coo_matrix((np.ones(len(eg)), (g_local, len(ug) + d_local)), shape=(len(ug) + len(ud),) * 2)
        _, label = connected_components(graph, directed=False)
        gt_per_comp = np.bincount(label[: len(ug)])
        multi_edge = gt_per_comp[label[g_local]] > 1
    else:
        label = np.zeros(0, dtype=np.int64)
        multi_edge = np.zeros(0, dtype=bool)
    star = ~multi_edge
    sg, sj, so = eg[star], ej[star], eo[star]
    ss = score[sj]
    sigd = det_ig[sj]
    sgig = gt_ig[sg]

    # First pass on single-ground-truth components: the highest-scoring candidate (lowest index on ties).
    tp_scores = []
    live = np.flatnonzero(ss > _NO_DETECTION)  # the devkit's first pass takes no score at or below NO_DETECTION
    if len(live):
        order = live[np.lexsort((sj[live], -ss[live], sg[live]))]
        first = order[np.r_[True, sg[order][1:] != sg[order][:-1]]]
        hit = (sigd[first] == 0) & (sgig[first] == 0)
        tp_scores.append(ss[first][hit])
        notfn_s = ss[first][sgig[first] == 0]  # the ground truth is not missed once its best candidate is in
    else:
        notfn_s = np.zeros(0)

    # Second pass on them: among active valid candidates the largest overlap wins (lowest index on ties).
    e0 = np.flatnonzero(sigd == 0)
    g0, j0, o0, s0 = sg[e0], sj[e0], so[e0], ss[e0]
    if len(e0):
        rank = np.empty(len(e0), dtype=np.int64)
        rank[np.lexsort((-j0, o0))] = np.arange(len(e0))  # higher = better: overlap, then lower index
        order = np.lexsort((-s0, g0))  # by ground truth, then descending score
        gs = g0[order]
        start = np.r_[True, gs[1:] != gs[:-1]]
        gid = np.cumsum(start) - 1
        big = len(e0) + 1
        best_rank = np.maximum.accumulate(gid * big + rank[order]) - gid * big
        inv = np.empty(len(e0), dtype=np.int64)
        inv[rank] = np.arange(len(e0))
        best = inv[best_rank]  # index into e0 of the chosen detection after each activation
        v_ndc = (~det_dc[j0[best]]).astype(np.int64)
        sim0 = (1.0 + np.cos(gt.alpha[g0] - det.alpha[j0])) / 2.0
        v_sim = sim0[best]
        d_ndc = v_ndc - np.where(start, 0, np.roll(v_ndc, 1))
        d_sim = v_sim - np.where(start, 0.0, np.roll(v_sim, 1))
        s_sorted = s0[order]
        counted = gt_ig[gs] == 0
        tp_s, tp_w = s_sorted[start & counted], np.ones(int(np.sum(start & counted)), dtype=np.int64)
        chosen_s, chosen_w = s_sorted, d_ndc
        sim_s, sim_w = s_sorted[counted], d_sim[counted]
    else:
        tp_s = chosen_s = sim_s = np.zeros(0)
        tp_w = chosen_w = np.zeros(0, dtype=np.int64)
        sim_w = np.zeros(0)

    # Valid detections outside multi-ground-truth components: false positives unless chosen or DontCare.
    in_multi = np.zeros(len(det), dtype=bool)
    in_multi[ej[multi_edge]] = True
    base = (det_ig == 0) & ~in_multi & ~det_dc
    base_s = score[base]

    # Components with several ground-truth boxes: the devkit's loops, literally.
    comps = []
    if np.any(multi_edge):
        labels = label[g_local[multi_edge]]
        mg, mj, mo = eg[multi_edge], ej[multi_edge], eo[multi_edge]
        for lab in np.unique(labels):
            k = labels == lab
            gl = np.unique(mg[k])
            dl = np.unique(mj[k])
            gpos = {g: i for i, g in enumerate(gl)}
            dpos = {d: i for i, d in enumerate(dl)}
            edge = [[False] * len(dl) for _ in gl]
            ovl = [[0.0] * len(dl) for _ in gl]
            for g, d, o in zip(mg[k], mj[k], mo[k]):
                edge[gpos[g]][dpos[d]] = True
                ovl[gpos[g]][dpos[d]] = float(o)
            sim = ((1.0 + np.cos(gt.alpha[gl][:, None] - det.alpha[dl][None, :])) / 2.0).tolist()
            comp = (gt_ig[gl].tolist(), det_ig[dl].tolist(), score[dl].tolist(), det_dc[dl].tolist(), edge, ovl, sim)
            comps.append(comp)
            tp_scores.append(np.array(_devkit_frame(*comp, None), dtype=np.float64))

    tp_scores = np.concatenate(tp_scores) if tp_scores else np.zeros(0)
    thresholds = {n: get_thresholds(tp_scores, num_gt, n) for n in sampling}
    all_t = np.unique(np.concatenate(list(thresholds.values())))

    tp = _count_at_or_above(tp_s, tp_w, all_t)
    fp = _count_at_or_above(base_s, np.ones(len(base_s), dtype=np.int64), all_t) - _count_at_or_above(
        chosen_s, chosen_w, all_t
    )
    notfn = _count_at_or_above(notfn_s, np.ones(len(notfn_s), dtype=np.int64), all_t)
    sim = _count_at_or_above(sim_s, sim_w, all_t).astype(np.float64)
    for comp in comps:
        cache = {}
        scores = comp[2]
        n_counted = sum(1 for x in comp[0] if x == 0)
        for ti, t in enumerate(all_t):
            key = tuple(s >= t for s in scores)  # the outcome depends only on which detections are active
            if key not in cache:
                cache[key] = _devkit_frame(*comp, float(t))
            ctp, cfp, cfn, csim = cache[key]
            tp[ti] += ctp
            fp[ti] += cfp
            notfn[ti] += n_counted - cfn
            sim[ti] += csim
    fn = num_gt - notfn
    out = {"num_gt": num_gt}
    for n, thr in thresholds.items():
        idx = np.searchsorted(all_t, thr)
        out[n] = (thr, _Stats(tp[idx], fp[idx], fn[idx], sim[idx]))
    return out


def _curves(stats: _Stats, num_thresholds: int, num_points: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interpolated precision, AOS and recall at ``num_points`` steps (devkit ``eval_class``)."""
    precision = np.zeros(num_points)
    aos = np.zeros(num_points)
    recall = np.zeros(num_points)
    k = min(num_thresholds, num_points)
    for i in range(k):
        tp, fp, fn = int(stats.tp[i]), int(stats.fp[i]), int(stats.fn[i])
        # tp + fp = 0 at a threshold needs every true positive of the first pass to be absorbed in the
        # second (contrived); the devkit would divide 0 by 0 there, we count precision 0.
        recall[i] = tp / (tp + fn) if tp + fn > 0 else 0.0
        precision[i] = tp / (tp + fp) if tp + fp > 0 else 0.0
        aos[i] = stats.similarity[i] / (tp + fp) if tp + fp > 0 else 0.0
    for i in range(k):
        precision[i] = precision[i:].max()
        aos[i] = aos[i:].max()
    return precision, aos, recall  # recall as measured: it rises along the thresholds (devkit ``eval_class``)


def _mean_ap(values: np.ndarray, indices: Sequence[int]) -> float:
    """Sum in index order, then ``/ count * 100`` (the Python port's ``get_mAP`` / ``get_mAP_R40``)."""
    total = 0.0
    for i in indices:
        total = total + float(values[i])
    return total / len(indices) * 100.0


# ------------------------------------------------------------------------------------------ public API
def evaluate(
    gt: Mapping[str, Sequence[KittiObject]],
    det: Mapping[str, Sequence[KittiObject]],
    classes: Sequence[str] = CLASSES,
    r11_points: int = 41,
    progress: bool = False,
) -> KittiEvalResult:
    """Score detections against ground truth as the KITTI devkit does.

    Parameters
    ----------
    gt : mapping frame -> list of KittiObject
        Ground truth of every evaluated frame (a frame with no objects maps to an empty list).
    det : mapping frame -> list of KittiObject
        Detections with scores; a frame of ``gt`` missing here has no detections. A frame that is
        not in ``gt`` is an error.
    classes : sequence of str
        Any of ``Car``, ``Pedestrian``, ``Cyclist`` (case-insensitive).
    r11_points : int
        41 (default): R11 as every fourth point of the 41-step curve, as the Python ports that report R40
        and R11 together (kitti_object_eval_python, OpenPCDet's ``get_mAP``, mmdet3d); 11: R11 from its
        own 11-step threshold sampling, as the pre-2019 C++ devkit did with ``N_SAMPLE_PTS = 11``.
    progress : bool
        Show a progress bar on stderr.

    Returns
    -------
    KittiEvalResult
        Rows ``Class`` (strict IoU) and ``Class@0.5`` / ``Class@0.25`` (loose) for each class that has
        ground truth counted in at least one difficulty.
    """
    if not gt:
        raise EvalError("no ground-truth frames to evaluate")
    extra = sorted(set(det) - set(gt))
    if extra:
        raise EvalError(f"detections for frame {extra[0]} which has no ground truth ({len(extra)} such frames)")
    frames = sorted(gt)
    g = _Objects.build(frames, gt, detections=False)
    d = _Objects.build(frames, det, detections=True)
    return _evaluate_objects(len(frames), g, d, classes, r11_points, progress)


def _evaluate_objects(F: int, g: _Objects, d: _Objects, classes, r11_points: int, progress: bool) -> KittiEvalResult:
    """:func:`evaluate` on objects already in arrays (``F`` frames)."""
    classes = normalise_classes(classes)
    if r11_points not in (11, 41):
        raise EvalError(f"r11_points must be 11 or 41, got {r11_points}")
    aos_ok = bool(np.all(d.alpha != INVALID_ALPHA))

    relevant_types = {c.lower() for c in classes} | {
        NEIGHBOUR_CLASS[c.lower()] for c in classes if c.lower() in NEIGHBOUR_CLASS
    }
    gt_rel = np.flatnonzero(np.isin(g.type, list(relevant_types)))
    det_height = np.abs(d.bbox[:, 1] - d.bbox[:, 3])
    det_rel = np.flatnonzero(np.isin(d.type, [c.lower() for c in classes]) | (det_height < max(MIN_HEIGHT_PX)))
    pairs = _pair_overlaps(g, d, gt_rel, det_rel, F)
    dc_cover = _dontcare_cover(g, d, det_rel, F)
    gt_height = g.bbox[:, 3] - g.bbox[:, 1]

    sampling = (41, 11) if r11_points == 11 else (41,)
    rows = []
    tasks = [(c, k) for c in classes for k in range(3)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="eval", unit="step", leave=False, disable=None)
    for cls in classes:
        c = cls.lower()
        per_iou = {"strict": {}, "loose": {}}
        num_gt = []
        for k in range(3):
            # cleanData: 1 the class, 0 its neighbour (ignored), -1 anything else (not looked at).
            neighbour = g.type == NEIGHBOUR_CLASS[c] if c in NEIGHBOUR_CLASS else np.zeros(len(g), dtype=bool)
            valid = np.where(g.type == c, 1, np.where(neighbour, 0, -1))
            ignore = (
                (g.occluded > MAX_OCCLUSION[k]) | (g.truncated > MAX_TRUNCATION[k]) | (gt_height <= MIN_HEIGHT_PX[k])
            )
            gt_ig = np.where((valid == 1) & ~ignore, 0, np.where((valid == 0) | ((valid == 1) & ignore), 1, -1))
            det_ig = np.where(det_height < MIN_HEIGHT_PX[k], 1, np.where(d.type == c, 0, -1))
            num_gt.append(int(np.sum(gt_ig == 0)))
            cache = {}
            for which, table in (("strict", STRICT_IOU), ("loose", LOOSE_IOU)):
                for mi, metric in enumerate(METRICS):
                    thr = table[cls][mi]
                    if (metric, thr) not in cache:
                        cache[(metric, thr)] = _evaluate_one(
                            g, d, pairs, dc_cover[metric], gt_ig, det_ig, metric, thr, sampling
                        )
                    per_iou[which][(metric, k)] = cache[(metric, thr)]
            if bar is not None:
                bar.update(1)
        if num_gt[2] == 0 and num_gt[1] == 0 and num_gt[0] == 0:
            continue
        for which, table, suffix in (("strict", STRICT_IOU, ""), ("loose", LOOSE_IOU, _loose_suffix(cls))):
            aps = {}
            curves = {}
            for metric in (*METRICS, "aos"):
                r40, r11 = [], []
                for k in range(3):
                    res = per_iou[which][("2d" if metric == "aos" else metric, k)]
                    thr41, st41 = res[41]
                    p41, a41, rc41 = _curves(st41, len(thr41), 41)
                    curve41 = a41 if metric == "aos" else p41
                    if r11_points == 11:
                        thr11, st11 = res[11]
                        p11, a11, _ = _curves(st11, len(thr11), 11)
                        curve11 = a11 if metric == "aos" else p11
                        r11.append(_mean_ap(curve11, range(11)))
                    else:
                        r11.append(_mean_ap(curve41, range(0, 41, 4)))
                    r40.append(_mean_ap(curve41, range(1, 41)))
                    curves[(metric, DIFFICULTIES[k])] = PRCurve(p41, a41, rc41)
                if metric == "aos" and not aos_ok:
                    r40 = r11 = [math.nan] * 3
                aps[metric] = APValues(tuple(r40), tuple(r11))
            rows.append(
                ClassAP(
                    key=cls + suffix,
                    class_name=cls,
                    iou=table[cls],
                    ap_2d=aps["2d"],
                    ap_bev=aps["bev"],
                    ap_3d=aps["3d"],
                    aos=aps["aos"],
                    num_gt=tuple(num_gt),
                    curves=curves,
                )
            )
    if bar is not None:
        bar.close()
    return KittiEvalResult(
        rows=tuple(rows),
        num_frames=F,
        num_gt_objects=len(g),
        num_detections=len(d),
        aos_computed=aos_ok,
        r11_points=r11_points,
    )


def _loose_suffix(cls: str) -> str:
    return f"@{LOOSE_IOU[cls][1]:g}"


def normalise_classes(classes: Sequence[str] | str) -> tuple[str, ...]:
    """``"car,Pedestrian"`` or a list -> canonical names (``("Car", "Pedestrian")``); unknown names are an error."""
    if isinstance(classes, str):
        classes = [c for c in classes.split(",")]
    canon = {c.lower(): c for c in CLASSES}
    out = []
    for c in classes:
        name = c.strip()
        if name.lower() not in canon:
            raise InputError(f"unknown class {name!r}: choose from {', '.join(CLASSES)}")
        if canon[name.lower()] not in out:
            out.append(canon[name.lower()])
    if not out:
        raise InputError("no class to evaluate")
    return tuple(out)


@dataclass(frozen=True)
class LabelFolders:
    """Ground truth and detections read from two label folders."""

    gt: dict
    det: dict
    missing_det: tuple[str, ...]


def _check_folder(path: Path) -> None:
    if not path.exists():
        raise InputError(f"{path}: folder not found")
    if not path.is_dir():
        raise InputError(f"{path}: not a folder")


def read_label_folder(path: str | Path, require_score: bool) -> dict[str, list[KittiObject]]:
    """All ``*.txt`` label files of a folder, keyed by stem; errors name the file and line."""
    path = Path(path)
    _check_folder(path)
    return {f.stem: read_labels(f, require_score=require_score) for f in sorted(path.glob("*.txt")) if f.is_file()}


def read_frame_list(path: str | Path) -> tuple[str, ...]:
    """Frame names, one a line (KITTI ``ImageSets/val.txt``: ``000001``); blank lines skipped, order kept."""
    path = Path(path)
    lines = read_text(path, "frame list").split()
    names = tuple(dict.fromkeys(n[:-4] if n.endswith(".txt") else n for n in lines))
    if not names:
        raise InputError(f"{path}: empty frame list")
    return names


def read_label_folders(gt_dir: str | Path, det_dir: str | Path, frames: Sequence[str] | None = None) -> LabelFolders:
    """Read a ground-truth folder and a detection folder for :func:`evaluate`.

    Parameters
    ----------
    frames : sequence of str, optional
        Evaluate only these frames (a split such as KITTI's ``val.txt``): each needs a ground-truth
        file; detection files of other frames are not read. Without it every ground-truth file is
        a frame, and a detection file whose frame has no ground-truth file is an error naming it.

    A ground-truth frame without a detection file has no detections (listed in ``missing_det``); an
    empty ground-truth folder is an error.
    """
    gt_dir, det_dir = Path(gt_dir), Path(det_dir)
    _check_folder(gt_dir)
    _check_folder(det_dir)
    if frames is None:
        gt = read_label_folder(gt_dir, require_score=False)
        if not gt:
            raise EvalError(f"{gt_dir}: no ground-truth label files (*.txt)")
    else:
        gt = {name: read_labels(gt_dir / f"{name}.txt") for name in frames}
    det_files = sorted(f for f in det_dir.glob("*.txt") if f.is_file())
    extra = [f for f in det_files if f.stem not in gt]
    if extra and frames is None:
        raise EvalError(
            f"{extra[0]}: detection file for a frame with no ground truth in {gt_dir}"
            + (f" ({len(extra)} such files)" if len(extra) > 1 else "")
        )
    det = {f.stem: read_labels(f, require_score=True) for f in det_files if f.stem in gt}
    missing = tuple(sorted(set(gt) - set(det)))
    return LabelFolders(gt=gt, det=det, missing_det=missing)


# ------------------------------------------------------------------------------- fast folder path
def _read_rows(path: Path, detections: bool) -> tuple[list[str], np.ndarray, bool]:
    """Types and ``(N, 15)`` numbers of one label file, parsed in bulk, and whether any line has a score.

    Anything unusual (wrong field count, non-numbers, NaN, a field beyond ``LABEL_FIELD_LIMIT``, a non-integer
    occlusion, a 2D box whose left edge is right of its right edge or its top below its bottom, a score on a
    ground-truth line) goes through
    :func:`geomono.kitti.read_labels`, which names the file and line of an error, so both paths accept and
    reject exactly the same files.
    """
    text = read_text(path, "label file", LabelFormatError)  # read_labels's own reader: its errors, its BOM rule
    parts = [line.split() for line in text.splitlines() if line.strip()]
    want = 16 if detections else 15
    if all(len(p) == want for p in parts):
        try:
            nums = np.array([p[1:] for p in parts], dtype=np.float64).reshape(len(parts), want - 1)
        except ValueError:
            nums = None
        ordered = nums is not None and np.all(nums[:, 3] <= nums[:, 5]) and np.all(nums[:, 4] <= nums[:, 6])
        bounded = nums is not None and np.all(np.abs(nums[:, :14]) <= LABEL_FIELD_LIMIT)
        if ordered and bounded and np.all(np.isfinite(nums)) and np.all(nums[:, 1] == np.round(nums[:, 1])):
            if not detections:
                nums = np.column_stack([nums, np.zeros(len(nums))])
            return [p[0].lower() for p in parts], nums, detections and bool(parts)
    objects = read_labels(path, require_score=detections)  # raises with file:line, or parses the odd file
    return [o.type.lower() for o in objects], _rows_of(objects), any(o.score is not None for o in objects)


@dataclass(frozen=True)
class FolderEvaluation:
    """:func:`evaluate_folders`' answer: the result and the frames that had no detection file."""

    result: KittiEvalResult
    missing_det: tuple[str, ...]
    #: ground-truth frames with a score on a line (KITTI's ground truth has 15 fields): detections given as --gt?
    scored_gt: tuple[str, ...] = ()


def evaluate_folders(
    gt_dir: str | Path,
    det_dir: str | Path,
    classes: Sequence[str] = CLASSES,
    frames: Sequence[str] | None = None,
    r11_points: int = 41,
    progress: bool = False,
) -> FolderEvaluation:
    """:func:`evaluate` on two label folders, with :func:`read_label_folders`' rules, reading in bulk.

    Same numbers as ``evaluate(read_label_folders(...).gt, ...det, ...)``, faster on large folders.
    """
    gt_dir, det_dir = Path(gt_dir), Path(det_dir)
    classes = normalise_classes(classes)
    _check_folder(gt_dir)
    _check_folder(det_dir)
    if frames is None:
        gt_files = {f.stem: f for f in sorted(gt_dir.glob("*.txt")) if f.is_file()}
        if not gt_files:
            raise EvalError(f"{gt_dir}: no ground-truth label files (*.txt)")
    else:
        gt_files = {name: gt_dir / f"{name}.txt" for name in frames}
        lacking = [f for f in gt_files.values() if not f.is_file()]
        if lacking:  # said first: "no detection file" for a listed frame with no ground truth misled
            raise EvalError(
                f"{lacking[0]}: label file not found (a frame of the list with no ground truth"
                + (f"; {len(lacking)} such frames)" if len(lacking) > 1 else ")")
            )
    det_files = {f.stem: f for f in sorted(det_dir.glob("*.txt")) if f.is_file()}
    extra = [f for name, f in det_files.items() if name not in gt_files]
    if extra and frames is None:
        raise EvalError(
            f"{extra[0]}: detection file for a frame with no ground truth in {gt_dir}"
            + (f" ({len(extra)} such files)" if len(extra) > 1 else "")
        )
    names = sorted(gt_files)
    if names and not any(name in det_files for name in names):
        # an empty folder, a KITTI root for its label folder, other stems: a table of zeros and exit 0 said nothing
        # but "no detection file" per frame (a detector that found nothing writes empty files)
        raise EvalError(
            f"{det_dir}: no detection file for any of the {len(names)} ground-truth frame(s) (e.g. {names[0]}.txt): "
            "not the detections of these frames?"
        )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(names), desc="read", unit="frame", leave=False, disable=None)
    parts = {True: ([], [], []), False: ([], [], [])}
    scored_gt = []
    for i, name in enumerate(names):
        for is_det, path in ((False, gt_files[name]), (True, det_files.get(name))):
            if path is None:
                continue
            types, rows, scored = _read_rows(path, is_det)
            if scored and not is_det:
                scored_gt.append(name)
            fid, ty, nums = parts[is_det]
            fid.append(np.full(len(rows), i, dtype=np.int64))
            ty.extend(types)
            nums.append(rows)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    objs = {}
    for is_det, (fid, ty, nums) in parts.items():
        objs[is_det] = _Objects.from_rows(
            np.concatenate(fid) if fid else np.zeros(0, dtype=np.int64),
            ty,
            np.concatenate(nums) if nums else np.zeros((0, 15)),
        )
    result = _evaluate_objects(len(names), objs[False], objs[True], classes, r11_points, progress)
    missing = tuple(n for n in names if n not in det_files)
    return FolderEvaluation(result=result, missing_det=missing, scored_gt=tuple(scored_gt))
