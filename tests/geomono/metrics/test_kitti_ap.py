"""KITTI AP: hand-computed cases, a literal transcription of the devkit as a reference, invariances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geomono.errors import EvalError, InputError, LabelFormatError
from geomono.kitti import KittiObject, read_labels, write_labels
from geomono.metrics import kitti_ap as kitti_ap_module
from geomono.metrics.iou import iou_2d, iou_3d, iou_bev
from geomono.metrics.kitti_ap import (
    evaluate,
    evaluate_folders,
    get_thresholds,
    read_label_folders,
)

# The devkit's own tables, written out here (not imported from the module under test, which the reference
# below would otherwise copy, right or wrong): evaluate_object.cpp's MIN_HEIGHT, MAX_OCCLUSION,
# MAX_TRUNCATION and MIN_OVERLAP (per class: 2D, BEV, 3D), and the Python port's looser "@0.5" table.
MIN_HEIGHT_PX = (40, 25, 25)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
STRICT_IOU = {"Car": (0.7, 0.7, 0.7), "Pedestrian": (0.5, 0.5, 0.5), "Cyclist": (0.5, 0.5, 0.5)}
LOOSE_IOU = {"Car": (0.7, 0.5, 0.5), "Pedestrian": (0.5, 0.25, 0.25), "Cyclist": (0.5, 0.25, 0.25)}


def test_the_difficulty_and_overlap_tables_are_the_devkits():
    assert kitti_ap_module.MIN_HEIGHT_PX == MIN_HEIGHT_PX
    assert kitti_ap_module.MAX_OCCLUSION == MAX_OCCLUSION
    assert kitti_ap_module.MAX_TRUNCATION == MAX_TRUNCATION
    assert kitti_ap_module.STRICT_IOU == STRICT_IOU
    assert kitti_ap_module.LOOSE_IOU == LOOSE_IOU


# --------------------------------------------------------------------------------------------- helpers
def car(
    x=0.0,
    z=20.0,
    ry=0.0,
    top=150.0,
    height=60.0,
    left=100.0,
    score=None,
    type="Car",
    occ=0,
    trunc=0.0,
    alpha=None,
    h=1.5,
    w=1.6,
    l=3.9,
):
    """A box with a consistent-enough 2D box; 2D and 3D are independent for the scorer."""
    return KittiObject(
        type=type,
        truncated=trunc,
        occluded=occ,
        alpha=ry if alpha is None else alpha,
        bbox=(left, top, left + 1.2 * height, top + height),
        dimensions=(h, w, l),
        location=(x, 1.6, z),
        rotation_y=ry,
        score=score,
    )


def grid_scene(n_frames=20, per_frame=4, cls="Car", dims=(1.5, 1.6, 3.9)):
    """Well-separated objects (no overlap between any two), enough of them for recall sampling to mean something."""
    gt = {}
    for f in range(n_frames):
        objs = []
        for k in range(per_frame):
            objs.append(car(x=-12 + 8 * k, z=15 + f % 5, left=10 + 300 * k, type=cls, h=dims[0], w=dims[1], l=dims[2]))
        gt[f"{f:06d}"] = objs
    return gt


def as_det(objs, score=0.9):
    return [o.with_(score=score) for o in objs if o.type != "DontCare"]


def ap(result, key, metric, sampling="R40"):
    return getattr(result[key].metric(metric), sampling)


# ----------------------------------------------------------------------------------------- hand cases
def test_all_found_exactly_is_100():
    gt = grid_scene()
    det = {k: as_det(v, 0.5 + 0.01 * i) for i, (k, v) in enumerate(gt.items())}
    r = evaluate(gt, det, ["Car"])
    for key in ("Car", "Car@0.5"):
        for m in ("2d", "bev", "3d", "aos"):
            for s in ("R40", "R11"):
                assert ap(r, key, m, s) == pytest.approx((100.0, 100.0, 100.0), abs=1e-9)
    assert r["Car"].num_gt == (80, 80, 80)
    assert set(r.to_dict()) == {"Car", "Car@0.5"}


def test_half_found_r40_and_r11():
    # 80 cars, detections for exactly the 40 of even frames; precision 1 up to recall 0.5.
    gt = grid_scene()
    det = {k: (as_det(v, 0.9) if i % 2 == 0 else []) for i, (k, v) in enumerate(gt.items())}
    r = evaluate(gt, det, ["Car"])
    # R40: thresholds at recall 0, 1/40, ..., 20/40 -> points 1..20 have precision 1 -> 20/40.
    assert ap(r, "Car", "3d") == pytest.approx((50.0,) * 3)
    # R11: recall 0, 0.1, ..., 0.5 -> 6 of 11 points.
    assert ap(r, "Car", "3d", "R11") == pytest.approx((6 / 11 * 100,) * 3)


def test_shift_40cm_passes_loose_not_strict():
    # ry = 0: the length (3.9 m) lies along x, the width (1.6 m) along z. Shifted 0.4 m sideways (z):
    # BEV IoU = 1.2 / 2.0 = 0.6, the same in 3D (full vertical overlap); the 2D box is unchanged.
    gt = grid_scene()
    det = {
        k: [o.with_(score=0.9, location=(o.location[0], o.location[1], o.location[2] + 0.4)) for o in v]
        for k, v in gt.items()
    }
    r = evaluate(gt, det, ["Car"])
    assert ap(r, "Car", "2d") == pytest.approx((100.0,) * 3)
    assert ap(r, "Car", "bev") == pytest.approx((0.0,) * 3)
    assert ap(r, "Car", "3d") == pytest.approx((0.0,) * 3)
    assert ap(r, "Car@0.5", "bev") == pytest.approx((100.0,) * 3)
    assert ap(r, "Car@0.5", "3d") == pytest.approx((100.0,) * 3)


def test_van_is_ignored_not_counted_for_car():
    gt = grid_scene()
    # A Van in every frame: detecting it as a Car is no false positive, missing it no false negative.
    for f in gt:
        gt[f].append(car(x=20, z=30, left=1100, type="Van"))
    det_with = {k: as_det(v, 0.9) for k, v in gt.items()}
    for objs in det_with.values():
        objs[-1] = objs[-1].with_(type="Car")
    det_without = {k: as_det(v[:-1], 0.9) for k, v in gt.items()}
    for det in (det_with, det_without):
        r = evaluate(gt, det, ["Car"])
        assert ap(r, "Car", "3d") == pytest.approx((100.0,) * 3)
        assert r["Car"].num_gt == (80, 80, 80)


def test_person_sitting_is_ignored_for_pedestrian():
    gt = grid_scene(cls="Pedestrian", dims=(1.7, 0.6, 0.8))
    for f in gt:
        gt[f].append(car(x=20, z=30, left=1100, type="Person_sitting", h=1.2, w=0.6, l=0.8))
    det = {k: [o.with_(score=0.9, type="Pedestrian") for o in v] for k, v in gt.items()}
    r = evaluate(gt, det, ["Pedestrian"])
    assert ap(r, "Pedestrian", "3d") == pytest.approx((100.0,) * 3)
    assert r["Pedestrian"].num_gt == (80, 80, 80)


def test_dontcare_region_absorbs_2d_false_positive():
    gt = grid_scene()
    for f in gt:
        gt[f].append(KittiObject(type="DontCare", truncated=-1, occluded=-1, alpha=-10, bbox=(1000, 100, 1200, 300)))
    # A false positive inside every DontCare region, with the top score.
    fp = car(x=25, z=40, left=1050, top=150, height=60, score=0.99)
    det = {k: as_det(v, 0.9) + [fp] for k, v in gt.items()}
    r = evaluate(gt, det, ["Car"])
    assert ap(r, "Car", "2d") == pytest.approx((100.0,) * 3)
    # BEV/3D: the DontCare rows carry no 3D box (-1000 m), so the same detection is a false positive there:
    # 80 true positives and 20 top-scored false positives, precision 2k / (2k + 20) at recall k / 40, whose
    # interpolation (best precision at any higher recall) is 80 / 100 everywhere.
    assert ap(r, "Car", "3d") == pytest.approx((80.0,) * 3)


def test_false_positive_with_top_score():
    gt = grid_scene()  # 80 cars
    det = {k: as_det(v, 0.5) for k, v in gt.items()}
    det["000000"].append(car(x=30, z=50, left=1100, score=0.99))  # one FP above every TP
    r = evaluate(gt, det, ["Car"])
    # Precision at recall k/40 (k >= 1) is 2k/(2k + 1); the interpolation keeps the best to the right.
    expected40 = sum(max((2 * j) / (2 * j + 1) for j in range(k, 41)) for k in range(1, 41)) / 40 * 100
    assert ap(r, "Car", "3d")[1] == pytest.approx(expected40, abs=1e-9)
    assert 95 < ap(r, "Car", "3d")[1] < 100


def test_detection_below_min_height_is_ignored():
    gt = grid_scene()
    det = {k: as_det(v, 0.9) for k, v in gt.items()}
    # Unmatched 30 px tall detections: ignored for easy (< 40 px), false positives for moderate/hard.
    small = car(x=30, z=50, left=1100, height=30, score=0.99)
    for f in det:
        det[f].append(small)
    r = evaluate(gt, det, ["Car"])
    e, m, h = ap(r, "Car", "2d")
    assert e == pytest.approx(100.0)
    # Moderate/hard: 80 TPs and 20 top-scored FPs -> interpolated precision 80 / 100 at every recall.
    assert (m, h) == pytest.approx((80.0, 80.0))


def test_ground_truth_below_min_height_not_counted():
    gt = grid_scene()
    for f in gt:
        gt[f].append(car(x=20, z=30, left=1100, height=30))  # 30 px: hard/moderate count it, easy ignores
    det = {k: as_det(v[:-1], 0.9) for k, v in gt.items()}
    r = evaluate(gt, det, ["Car"])
    assert r["Car"].num_gt == (80, 100, 100)
    assert ap(r, "Car", "2d")[0] == pytest.approx(100.0)
    # Moderate: 80 of 100 found at precision 1: R40 thresholds at recall 0 .. 32/40 -> 32/40; R11 at 0 .. 0.8 -> 9/11.
    assert ap(r, "Car", "2d")[1] == pytest.approx(80.0)
    assert ap(r, "Car", "2d", "R11")[1] == pytest.approx(9 / 11 * 100)


def test_aos_reflects_orientation_and_invalid_alpha():
    gt = grid_scene()
    det = {k: [o.with_(score=0.9, alpha=o.alpha + math.pi / 2) for o in v] for k, v in gt.items()}
    r = evaluate(gt, det, ["Car"])
    assert ap(r, "Car", "aos") == pytest.approx((50.0,) * 3)  # (1 + cos 90 deg) / 2
    det["000000"][0] = det["000000"][0].with_(alpha=-10.0)
    r = evaluate(gt, det, ["Car"])
    assert not r.aos_computed and all(math.isnan(v) for v in ap(r, "Car", "aos"))


def test_class_without_ground_truth_left_out_and_no_detections_zero():
    gt = grid_scene()
    r = evaluate(gt, {}, ["Car", "Pedestrian"])
    assert r.keys() == ["Car", "Car@0.5"]
    assert ap(r, "Car", "2d") == (0.0, 0.0, 0.0)


def test_unknown_class_and_extra_frame_and_missing_score():
    gt = grid_scene(2)
    with pytest.raises(InputError):
        evaluate(gt, {}, ["Truck"])
    with pytest.raises(EvalError, match="no ground truth"):
        evaluate(gt, {"999999": []}, ["Car"])
    with pytest.raises(EvalError, match="no score"):
        evaluate(gt, {"000000": [car()]}, ["Car"])


# --------------------------------------------------------------------------------- getThresholds
def _thresholds_loop(v, n_gt, n_points):
    """getThresholds of the devkit, line for line."""
    v = sorted(v, reverse=True)
    t, current = [], 0.0
    for i in range(len(v)):
        l_recall = (i + 1) / float(n_gt)
        r_recall = (i + 2) / float(n_gt) if i < len(v) - 1 else l_recall
        if (r_recall - current) < (current - l_recall) and i < len(v) - 1:
            continue
        t.append(v[i])
        current += 1.0 / (n_points - 1.0)
    return t


@pytest.mark.parametrize("seed", range(6))
def test_get_thresholds_matches_loop(seed):
    rng = np.random.default_rng(seed)
    n_gt = int(rng.integers(1, 300))
    m = int(rng.integers(0, n_gt + 1))
    v = np.round(rng.uniform(0, 1, m), int(rng.integers(1, 4)))  # ties too
    for n in (41, 11):
        assert get_thresholds(v, n_gt, n).tolist() == _thresholds_loop(v.tolist(), n_gt, n)


# ------------------------------------------------------------------- literal devkit as the reference
def _devkit_overlaps(gt, det):
    """Per metric and frame: overlap matrices detection x ground truth and detection x DontCare (criterion 0)."""
    out = {}
    for metric, overlap_fn in (("2d", iou_2d), ("bev", iou_bev), ("3d", iou_3d)):

        def geom(objs, metric=metric):
            if metric == "2d":
                return np.array([o.bbox for o in objs], dtype=float).reshape(-1, 4)
            b = np.array([(*o.location, *o.dimensions, o.rotation_y) for o in objs], dtype=float).reshape(-1, 7)
            return b if metric == "3d" else b[:, [0, 2, 5, 4, 6]]

        per = {}
        for f in gt:
            g, d = gt[f], det.get(f, [])
            dc = [o for o in g if o.type.lower() == "dontcare"]
            ov = overlap_fn(geom(d), geom(g)) if d and g else np.zeros((len(d), len(g)))
            ovdc = overlap_fn(geom(d), geom(dc), criterion=0) if d and dc else np.zeros((len(d), len(dc)))
            per[f] = (ov.tolist(), ovdc.tolist())
        out[metric] = per
    return out


def _devkit_reference(gt, det, cls, difficulty, metric, min_overlap, n_points, overlaps):
    """``eval_class`` of evaluate_object.cpp transcribed loop by loop: returns (precision, aos) arrays."""
    c = cls.lower()
    frames = sorted(gt)
    data = []
    n_gt = 0
    v = []
    for f in frames:
        g, d = gt[f], det.get(f, [])
        ig_gt, ig_det = [], []
        for o in g:
            height = o.bbox[3] - o.bbox[1]
            t = o.type.lower()
            if t == c:
                valid = 1
            elif (c == "pedestrian" and t == "person_sitting") or (c == "car" and t == "van"):
                valid = 0
            else:
                valid = -1
            ignore = (
                o.occluded > MAX_OCCLUSION[difficulty]
                or o.truncated > MAX_TRUNCATION[difficulty]
                or height <= MIN_HEIGHT_PX[difficulty]
            )
            if valid == 1 and not ignore:
                ig_gt.append(0)
                n_gt += 1
            elif valid == 0 or (ignore and valid == 1):
                ig_gt.append(1)
            else:
                ig_gt.append(-1)
        for o in d:
            height = int(abs(o.bbox[1] - o.bbox[3]))
            if height < MIN_HEIGHT_PX[difficulty]:
                ig_det.append(1)
            elif o.type.lower() == c:
                ig_det.append(0)
            else:
                ig_det.append(-1)
        ov, ovdc = overlaps[metric][f]
        data.append((g, d, ig_gt, ig_det, ov, ovdc))

    def stats(g, d, ig_gt, ig_det, ov, ovdc, compute_fp, thresh):
        NO = -10000000  # the devkit's NO_DETECTION
        assigned = [False] * len(d)
        ign_thr = [compute_fp and o.score < thresh for o in d]
        tp = fp = fn = 0
        tps, delta = [], []
        for i in range(len(g)):
            if ig_gt[i] == -1:
                continue
            det_idx, valid, max_ov, ass_ign = -1, NO, 0.0, False
            for j in range(len(d)):
                if ig_det[j] == -1 or assigned[j] or ign_thr[j]:
                    continue
                o = ov[j][i]
                if not compute_fp and o > min_overlap and d[j].score > valid:
                    det_idx, valid = j, d[j].score
                elif compute_fp and o > min_overlap and (o > max_ov or ass_ign) and ig_det[j] == 0:
                    max_ov, det_idx, valid, ass_ign = o, j, 1, False
                elif compute_fp and o > min_overlap and valid == NO and ig_det[j] == 1:
                    det_idx, valid, ass_ign = j, 1, True
            if valid == NO and ig_gt[i] == 0:
                fn += 1
            elif valid != NO and (ig_gt[i] == 1 or ig_det[det_idx] == 1):
                assigned[det_idx] = True
            elif valid != NO:
                tp += 1
                tps.append(d[det_idx].score)
                delta.append(g[i].alpha - d[det_idx].alpha)
                assigned[det_idx] = True
        sim = -1
        if compute_fp:
            for j in range(len(d)):
                if not (assigned[j] or ig_det[j] == -1 or ig_det[j] == 1 or ign_thr[j]):
                    fp += 1
            nstuff = 0
            for i in range(len(ovdc[0]) if ovdc else 0):
                for j in range(len(d)):
                    if assigned[j] or ig_det[j] in (-1, 1) or ign_thr[j]:
                        continue
                    if ovdc[j][i] > min_overlap:
                        assigned[j] = True
                        nstuff += 1
            fp -= nstuff
            if tp > 0 or fp > 0:
                sim = sum((1.0 + math.cos(x)) / 2.0 for x in delta)
        return tp, fp, fn, sim, tps

    for item in data:
        v += stats(*item, False, 0)[4]
    thresholds = _thresholds_loop(v, n_gt, n_points)
    pr = [[0, 0, 0, 0.0] for _ in thresholds]
    for item in data:
        for t, th in enumerate(thresholds):
            tp, fp, fn, sim, _ = stats(*item, True, th)
            pr[t][0] += tp
            pr[t][1] += fp
            pr[t][2] += fn
            if sim != -1:
                pr[t][3] += sim
    precision = np.zeros(n_points)
    aos = np.zeros(n_points)
    for i, (tp, fp, _fn, sim) in enumerate(pr):
        precision[i] = tp / (tp + fp)
        aos[i] = sim / (tp + fp)
    for i in range(len(thresholds)):
        precision[i] = precision[i:].max()
        aos[i] = aos[i:].max()
    return precision, aos


def random_scene(rng, n_frames, duplicates=True):
    """Crowded random frames: overlapping ground truth, duplicates, small and mislabelled detections, DontCare."""
    types = ["Car", "Car", "Car", "Van", "Pedestrian", "Pedestrian", "Person_sitting", "Cyclist", "Truck"]
    gt, det = {}, {}
    for f in range(n_frames):
        objs = []
        cx, cz = rng.uniform(-5, 5), rng.uniform(10, 30)
        for _ in range(int(rng.integers(0, 9))):
            if objs and rng.uniform() < 0.35:  # a neighbour almost on top of the previous object: contention
                prev = objs[-1]
                t = prev.type if rng.uniform() < 0.7 else types[int(rng.integers(len(types)))]
                dims = tuple(d * rng.uniform(0.95, 1.05) for d in prev.dimensions)
                x, z = prev.location[0] + rng.normal(0, 0.3), prev.location[2] + rng.normal(0, 0.3)
                left, top = prev.bbox[0] + rng.normal(0, 5), prev.bbox[1] + rng.normal(0, 3)
                height = (prev.bbox[3] - prev.bbox[1]) * rng.uniform(0.9, 1.1)
                width = (prev.bbox[2] - prev.bbox[0]) * rng.uniform(0.9, 1.1)
            else:
                t = types[int(rng.integers(len(types)))]
                dims = (1.5, 1.6, 3.9) if t in ("Car", "Van", "Truck") else (1.7, 0.7, 0.9)
                dims = tuple(d * rng.uniform(0.9, 1.1) for d in dims)
                x, z = cx + rng.normal(0, 3.0), cz + rng.normal(0, 3.0)
                left, top = rng.uniform(0, 1000), rng.uniform(100, 200)
                height = rng.choice([rng.uniform(20, 45), rng.uniform(15, 120), rng.uniform(40, 120)])
                width = height * rng.uniform(0.5, 2.0)
            objs.append(
                KittiObject(
                    type=t,
                    truncated=float(rng.choice([0.0, 0.0, 0.1, 0.2, 0.4, 0.6])),
                    occluded=int(rng.choice([0, 0, 0, 1, 2, 3])),
                    alpha=rng.uniform(-math.pi, math.pi),
                    bbox=(left, top, left + width, top + height),
                    dimensions=dims,
                    location=(x, 1.6 + rng.normal(0, 0.1), z),
                    rotation_y=rng.uniform(-math.pi, math.pi) if rng.uniform() < 0.7 else 0.0,
                )
            )
        for _ in range(int(rng.integers(0, 3))):
            left, top = rng.uniform(0, 1000), rng.uniform(100, 200)
            objs.append(
                KittiObject(
                    type="DontCare", truncated=-1, occluded=-1, alpha=-10, bbox=(left, top, left + 150, top + 80)
                )
            )
        gt[f"{f:06d}"] = objs
        dets = []
        for o in objs:
            if o.type == "DontCare":
                continue
            for _ in range(int(rng.choice([0, 1, 1, 1, 2, 3]))):
                b = np.array(o.bbox) + rng.normal(0, 3, 4)
                loc = np.array(o.location) + rng.normal(0, 0.12, 3)
                t = o.type if rng.uniform() < 0.85 else types[int(rng.integers(len(types)))]
                score = float(np.round(rng.uniform(0, 1), 2))  # coarse scores: ties happen
                dets.append(
                    o.with_(
                        type=t,
                        bbox=tuple(b),
                        location=tuple(loc),
                        rotation_y=o.rotation_y + rng.normal(0, 0.1),
                        alpha=o.alpha + rng.normal(0, 0.3),
                        score=score,
                    )
                )
                if (
                    duplicates and rng.uniform() < 0.15
                ):  # an exact duplicate box (tied overlaps) with its own score and alpha
                    dets.append(dets[-1].with_(score=float(rng.uniform()), alpha=float(rng.uniform(-3, 3))))
        for _ in range(int(rng.integers(0, 4))):  # false positives, some inside DontCare regions
            left, top = rng.uniform(0, 1000), rng.uniform(100, 200)
            h = rng.uniform(15, 90)
            dets.append(
                KittiObject(
                    type=types[int(rng.integers(len(types)))],
                    alpha=rng.uniform(-3, 3),
                    bbox=(left, top, left + h, top + h),
                    dimensions=(1.5, 1.6, 3.9),
                    location=(cx + rng.normal(0, 3), 1.6, cz + rng.normal(0, 3)),
                    rotation_y=rng.uniform(-3, 3),
                    score=float(rng.uniform()),
                )
            )
        order = rng.permutation(len(dets))
        det[f"{f:06d}"] = [dets[i] for i in order]
    return gt, det


@pytest.mark.parametrize("seed", [0, 1])
def test_matches_literal_devkit_on_crowded_random_scenes(seed, monkeypatch):
    import geomono.metrics.kitti_ap as kitti_ap

    calls = []
    literal = kitti_ap._devkit_frame
    monkeypatch.setattr(kitti_ap, "_devkit_frame", lambda *a: calls.append(1) or literal(*a))
    rng = np.random.default_rng(seed)
    gt, det = random_scene(rng, 60)
    r = evaluate(gt, det, ["Car", "Pedestrian", "Cyclist"], r11_points=11)
    assert len(calls) > 50, "the scene must exercise components where several ground-truth boxes compete"
    overlaps = _devkit_overlaps(gt, det)
    checked = 0
    for row in r.rows:
        table = LOOSE_IOU if "@" in row.key else STRICT_IOU
        for mi, metric in enumerate(("2d", "bev", "3d")):
            thr = table[row.class_name][mi]
            for k in range(3):
                for n, sampling in ((41, "R40"), (11, "R11")):
                    prec, aos = _devkit_reference(gt, det, row.class_name, k, metric, thr, n, overlaps)
                    idx = range(1, 41) if n == 41 else range(11)
                    assert getattr(row.metric(metric), sampling)[k] == pytest.approx(
                        sum(prec[i] for i in idx) / len(idx) * 100, abs=1e-9
                    )
                    if metric == "2d":
                        assert getattr(row.aos, sampling)[k] == pytest.approx(
                            sum(aos[i] for i in idx) / len(idx) * 100, abs=1e-9
                        )
                    checked += 1
    assert checked == 6 * 3 * 3 * 2
    assert sum(v > 10 for row in r.rows for v in row.ap_3d.R40) >= 6, "scene too hard to be a meaningful check"


def test_r11_from_41_points_option():
    rng = np.random.default_rng(7)
    gt, det = random_scene(rng, 40)
    r = evaluate(gt, det, ["Car"], r11_points=41)
    prec, _ = _devkit_reference(gt, det, "Car", 1, "3d", 0.7, 41, _devkit_overlaps(gt, det))
    assert r["Car"].ap_3d.R11[1] == pytest.approx(sum(prec[i] for i in range(0, 41, 4)) / 11 * 100, abs=1e-9)


# ----------------------------------------------------------------------------------------- invariances
def test_order_of_frames_and_detection_lines_changes_nothing():
    rng = np.random.default_rng(3)
    gt, det = random_scene(rng, 50, duplicates=False)
    ref = evaluate(gt, det).to_dict()
    perm = np.random.default_rng(4)
    # Renamed frames in another order, dict built in another order, detections of each frame shuffled:
    # the devkit's matching depends on line order only through exact ties (duplicate boxes: the first line
    # wins), absent here.
    names = list(gt)
    shuffled = [names[i] for i in perm.permutation(len(names))]
    gt2 = {n: gt[n] for n in shuffled}
    det2 = {}
    for n in shuffled:
        d = det[n]
        det2[n] = [d[i] for i in perm.permutation(len(d))]
    _close(evaluate(gt2, det2).to_dict(), ref)


def _close(a, b):
    assert a.keys() == b.keys()
    for k in a:
        for m in ("2d", "bev", "3d", "aos"):
            for s in ("R40", "R11"):
                assert a[k][m][s] == pytest.approx(b[k][m][s], abs=1e-9), (k, m, s)
    return True


def test_ground_truth_line_order_changes_nothing_without_contention():
    gt = grid_scene()
    det = {k: as_det(v, 0.3 + 0.6 * ((i * 7919) % 97) / 97) for i, (k, v) in enumerate(gt.items())}
    for k in list(det)[::3]:
        det[k] = det[k][:2]
    ref = evaluate(gt, det).to_dict()
    gt2 = {k: v[::-1] for k, v in gt.items()}
    _close(evaluate(gt2, det).to_dict(), ref)


# ----------------------------------------------------------------------------------------- real data
def test_self_evaluation_on_real_labels_is_100(kitti_object_root):
    labels = {p.stem: read_labels(p) for p in sorted((kitti_object_root / "label_2").glob("*.txt"))}
    # 16 frames hold only 11 easy cars: repeat them under new names so every class has 40+ counted objects.
    gt = {f"{rep:02d}{name}": objs for rep in range(12) for name, objs in labels.items()}
    det = {k: as_det(v, 0.8) for k, v in gt.items()}
    r = evaluate(gt, det)
    for row in r.rows:
        for m in ("2d", "bev", "3d", "aos"):
            for s in ("R40", "R11"):
                for k, v in enumerate(getattr(row.metric(m), s)):
                    if row.num_gt[k] >= 40:
                        assert v == pytest.approx(100.0, abs=1e-9), (row.key, m, s, k)
    assert r["Car"].num_gt[0] >= 40


# ----------------------------------------------------------------------------------------- folders
def test_read_label_folders_errors(tmp_path):
    gt_dir, det_dir = tmp_path / "gt", tmp_path / "det"
    gt_dir.mkdir()
    det_dir.mkdir()
    write_labels(gt_dir / "000000.txt", [car()])
    write_labels(gt_dir / "000001.txt", [car()])
    write_labels(det_dir / "000000.txt", [car(score=0.5)])
    folders = read_label_folders(gt_dir, det_dir)
    assert folders.missing_det == ("000001",)
    (det_dir / "000002.txt").write_text("")
    with pytest.raises(EvalError, match="000002.txt: detection file for a frame with no ground truth"):
        read_label_folders(gt_dir, det_dir)
    (det_dir / "000002.txt").unlink()
    (det_dir / "000000.txt").write_text(car().to_line() + "\n")
    with pytest.raises(LabelFormatError, match="000000.txt:1: detection without a score"):
        read_label_folders(gt_dir, det_dir)
    with pytest.raises(InputError, match="folder not found"):
        read_label_folders(tmp_path / "nope", det_dir)


def test_difficulty_boundaries_follow_the_devkit():
    # Ground truth: ignored when height <= min (40 px exactly is out of easy), occlusion > max, truncation > max.
    gt = grid_scene(n_frames=10, per_frame=1)
    extra = {
        "height_40": dict(height=40.0),
        "height_40.01": dict(height=40.01),
        "trunc_0.15": dict(trunc=0.15),
        "trunc_0.16": dict(trunc=0.16),
        "occ_1": dict(occ=1),
        "height_25": dict(height=25.0),
        "trunc_0.5": dict(trunc=0.5),
        "occ_2": dict(occ=2),
        "occ_3": dict(occ=3),
        "trunc_0.3": dict(trunc=0.3),
        "trunc_0.31": dict(trunc=0.31),
        "trunc_0.51": dict(trunc=0.51),
    }
    for f in gt:
        for k, kwargs in enumerate(extra.values()):
            gt[f].append(car(x=-40 + 9 * k, z=40, left=20 + 110 * k, **kwargs))
    r = evaluate(gt, {}, ["Car"])
    # easy: base + 40.01 + trunc 0.15; moderate adds 40, 0.16, occ 1, trunc 0.3; hard adds trunc 0.5, 0.31, occ 2.
    assert r["Car"].num_gt == (30, 70, 100)
    # Detections: ignored when |bottom - top| < min height, whatever their class; 40 px is not ignored.
    gt = grid_scene()
    det = {k: as_det(v, 0.9) for k, v in gt.items()}
    for f in det:
        det[f].append(car(x=30, z=50, left=1100, height=39.99, score=0.99, type="Pedestrian"))
    assert ap(evaluate(gt, det, ["Car"]), "Car", "2d")[0] == pytest.approx(100.0)
    for f in det:
        det[f][-1] = det[f][-1].with_(bbox=(1100, 150, 1148, 190), type="Car")  # 40 px exactly: a false positive
    assert ap(evaluate(gt, det, ["Car"]), "Car", "2d")[0] == pytest.approx(80.0)


def test_small_detection_of_another_class_absorbs_a_ground_truth():
    # Devkit quirk: a too-small detection of any class overlapping a ground truth makes it neither hit nor
    # miss (no FN), while the recall sampling still divides by every counted ground truth.
    gt = grid_scene()
    for f in gt:
        gt[f].append(car(x=30, z=50, left=1100, height=45))  # 45 px: counted in every difficulty
    det = {k: as_det(v[:-1], 0.9) for k, v in gt.items()}
    r = evaluate(gt, det, ["Car"])
    assert ap(r, "Car", "3d")[1] == pytest.approx(80.0)  # 80 of 100 found at precision 1
    assert r["Car"].curves[("3d", "moderate")].recall.max() == pytest.approx(0.8)
    # The same 3D box as a 24 px tall Pedestrian, scored above the thresholds (a lower score would leave
    # it inactive at every threshold): BEV/3D IoU 1, below the 25 px minimum.
    for f in det:
        det[f].append(car(x=30, z=50, left=1100, type="Pedestrian", score=0.95).with_(bbox=(1100, 150, 1154, 174)))
    r = evaluate(gt, det, ["Car"])
    prec, _ = _devkit_reference(gt, det, "Car", 1, "3d", 0.7, 41, _devkit_overlaps(gt, det))
    assert ap(r, "Car", "3d")[1] == pytest.approx(sum(prec[1:]) / 40 * 100, abs=1e-9)
    assert ap(r, "Car", "3d")[1] == pytest.approx(80.0)  # not a false positive, not a hit
    assert r["Car"].curves[("3d", "moderate")].recall.max() == pytest.approx(1.0)  # tp / (tp + fn): no misses
    assert ap(r, "Car", "2d")[1] == pytest.approx(80.0)  # in 2D the boxes barely overlap: plain misses
    assert r["Car"].curves[("2d", "moderate")].recall.max() == pytest.approx(0.8)


def test_folder_path_equals_object_path(tmp_path, kitti_object_root):
    rng = np.random.default_rng(11)
    gt, det = random_scene(rng, 40)
    real = {p.stem: read_labels(p) for p in sorted((kitti_object_root / "label_2").glob("*.txt"))}
    gt.update({f"r{k}": v for k, v in real.items()})  # real label lines (DontCare, -1 fields, 2-decimal text)
    det.update({f"r{k}": as_det(v, 0.6) for k, v in real.items()})
    gt_dir, det_dir = tmp_path / "gt", tmp_path / "det"
    gt_dir.mkdir()
    det_dir.mkdir()
    for name in gt:
        write_labels(gt_dir / f"{name}.txt", gt[name])
        if name != "000005":
            write_labels(det_dir / f"{name}.txt", det[name])
    # A ground-truth file with a score column on one line takes the line-by-line reader; same numbers.
    lines = (gt_dir / "000001.txt").read_text().splitlines()
    lines[0] += " 0.5"
    (gt_dir / "000001.txt").write_text("\n".join(lines) + "\n")
    folders = read_label_folders(gt_dir, det_dir)
    fast = evaluate_folders(gt_dir, det_dir)
    assert fast.missing_det == folders.missing_det == ("000005",)
    _close(fast.result.to_dict(), evaluate(folders.gt, folders.det).to_dict())
    # The same errors, naming the file and line.
    (det_dir / "000002.txt").write_text("Car 0 0 0.1 10 150 90 210 1.5 1.6 3.9 0 1.6 15 0\n")
    with pytest.raises(LabelFormatError, match="000002.txt:1: detection without a score"):
        evaluate_folders(gt_dir, det_dir)
    (det_dir / "000002.txt").write_text("Car 0 0.5 0.1 10 150 90 210 1.5 1.6 3.9 0 1.6 15 0 0.3\n")
    with pytest.raises(LabelFormatError, match="000002.txt:1: occluded must be an integer"):
        evaluate_folders(gt_dir, det_dir)
    (det_dir / "000002.txt").write_text("Car 0 0 0.1 10 150 90 210 1.5 1.6 3.9 0 1.6 inf 0 0.3\n")
    with pytest.raises(LabelFormatError, match="000002.txt:1: NaN or infinity"):
        evaluate_folders(gt_dir, det_dir)
    # a box with its left edge right of its right one: the bulk reader let it through, scored as valid
    (det_dir / "000002.txt").write_text("Car 0 0 0.1 90 150 10 210 1.5 1.6 3.9 0 1.6 15 0 0.3\n")
    with pytest.raises(LabelFormatError, match="000002.txt:1: 2D box"):
        evaluate_folders(gt_dir, det_dir)
    # a byte-order mark (some Windows editors) stuck to the first type, '\ufeffCar': that car was dropped
    one_gt, one_det = tmp_path / "gt1", tmp_path / "det1"
    one_gt.mkdir()
    one_det.mkdir()
    (one_gt / "000000.txt").write_text("\ufeff" + car().to_line() + "\n", encoding="utf-8")
    write_labels(one_det / "000000.txt", [car(score=0.9)])
    assert evaluate_folders(one_gt, one_det).result["Car"].num_gt == (1, 1, 1)


def test_matches_literal_devkit_on_real_labels_with_noisy_detections(kitti_object_root):
    labels = {p.stem: read_labels(p) for p in sorted((kitti_object_root / "label_2").glob("*.txt"))}
    rng = np.random.default_rng(21)
    gt, det = {}, {}
    for rep in range(4):
        for name, objs in labels.items():
            key = f"{rep}{name}"
            gt[key] = objs
            dets = []
            for o in objs:
                if o.type == "DontCare" or rng.uniform() < 0.2:
                    continue
                for _ in range(1 + int(rng.uniform() < 0.2)):
                    loc = np.array(o.location) + rng.normal(0, [0.15, 0.05, 0.4])
                    dets.append(
                        o.with_(
                            bbox=tuple(np.array(o.bbox) + rng.normal(0, 4, 4)),
                            location=tuple(loc),
                            rotation_y=o.rotation_y + rng.normal(0, 0.2),
                            alpha=o.alpha + rng.normal(0, 0.2),
                            type=o.type if o.type != "Van" or rng.uniform() < 0.5 else "Car",
                            score=float(rng.uniform()),
                        )
                    )
            det[key] = dets
    r = evaluate(gt, det, r11_points=11)
    r_default = evaluate(gt, det)  # R11 from every 4th point of the 41-step curve
    overlaps = _devkit_overlaps(gt, det)
    for row, row_default in zip(r.rows, r_default.rows):
        assert row_default.ap_3d.R40 == row.ap_3d.R40
        for mi, metric in enumerate(("2d", "bev", "3d")):
            table = LOOSE_IOU if "@" in row.key else STRICT_IOU
            for k in range(3):
                prec, _ = _devkit_reference(gt, det, row.class_name, k, metric, table[row.class_name][mi], 41, overlaps)
                got = row_default.metric(metric).R11[k]
                assert got == pytest.approx(sum(prec[i] for i in range(0, 41, 4)) / 11 * 100, abs=1e-9)
    for row in r.rows:
        table = LOOSE_IOU if "@" in row.key else STRICT_IOU
        for mi, metric in enumerate(("2d", "bev", "3d")):
            for k in range(3):
                for n, sampling in ((41, "R40"), (11, "R11")):
                    prec, aos = _devkit_reference(
                        gt, det, row.class_name, k, metric, table[row.class_name][mi], n, overlaps
                    )
                    idx = range(1, 41) if n == 41 else range(11)
                    got = getattr(row.metric(metric), sampling)[k]
                    assert got == pytest.approx(sum(prec[i] for i in idx) / len(idx) * 100, abs=1e-9)
                    if metric == "2d":
                        got_aos = getattr(row.aos, sampling)[k]
                        assert got_aos == pytest.approx(sum(aos[i] for i in idx) / len(idx) * 100, abs=1e-9)
    assert 20 < r["Car"].ap_2d.R40[1] < 100 and r["Car@0.5"].ap_3d.R40[1] > 5


def test_pair_blocks_change_nothing(monkeypatch):
    import geomono.metrics.kitti_ap as kitti_ap

    gt, det = random_scene(np.random.default_rng(5), 40)
    ref = evaluate(gt, det).to_dict()
    blocks = kitti_ap._frame_blocks
    monkeypatch.setattr(kitti_ap, "_frame_blocks", lambda a, b, n: blocks(a, b, n, max_pairs=30))
    assert len(kitti_ap._frame_blocks(np.arange(40), np.arange(40).repeat(10), 40)) > 5
    _close(evaluate(gt, det).to_dict(), ref)


def test_curve_recall_rises_as_measured_and_the_precision_is_interpolated():
    # The curve's recall was "interpolated" like precision: every entry read the final recall
    gt = grid_scene()
    det = {k: as_det(v, 0.5 + 0.01 * i) for i, (k, v) in enumerate(gt.items())}
    for k in list(det)[::2]:
        det[k] = det[k][:2]  # half the frames lose two cars: the recall ends at 0.75
    curve = evaluate(gt, det, ["Car"])["Car"].curves[("3d", "moderate")]
    n = int(np.count_nonzero(curve.recall))
    assert n > 20 and np.all(np.diff(curve.recall[:n]) >= 0)
    assert curve.recall[0] < 0.1 and curve.recall[n - 1] == pytest.approx(0.75)
    assert np.all(np.diff(curve.precision) <= 0)


def test_a_score_at_or_below_the_devkits_no_detection_value_never_counts():
    # The devkit's first pass takes no candidate scored at or below NO_DETECTION, -1e7 (the fast path took them:
    # AP 100, not 0); -1e4, as this file said before session 27's audit, is no bound (there AP 100, as the devkit)
    gt = grid_scene()
    det = {k: as_det(v, -2e7) for k, v in gt.items()}
    assert ap(evaluate(gt, det, ["Car"]), "Car", "3d")[1] == 0.0
    above = {k: as_det(v, -20000.0) for k, v in gt.items()}
    same = {k: as_det(v) for k, v in gt.items()}
    assert ap(evaluate(gt, above, ["Car"]), "Car", "3d")[1] == ap(evaluate(gt, same, ["Car"]), "Car", "3d")[1] > 0
    prec, _ = _devkit_reference(gt, det, "Car", 1, "3d", 0.7, 41, _devkit_overlaps(gt, det))
    assert sum(prec[1:]) == 0.0
