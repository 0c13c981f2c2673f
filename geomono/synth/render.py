"""Painter's-algorithm renderer of :mod:`geomono.synth.scene` groups with OpenCV polygon fills.

The image is rendered by the perturbed camera directly, so every line and box in it is exact:
a level-frame point ``X`` lands at ``K @ R_cam_level @ (X + t)``, where ``t = K^-1 P2[:, 3]`` is the
offset of camera 2 from the reference camera (KITTI's rectified camera 0) and the rig rotates
about camera 2's centre. Polygons are clipped at a near plane, drawn far to near by layer
(ground, far scenery, near things and objects), and an object-id buffer records which object
owns each pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from geomono.boxes import clip_polygon
from geomono.synth.scene import LAYER_FAR, LAYER_GROUND, LAYER_NEAR, Group

SHIFT = 4  # fixed-point bits of cv2.fillPoly coordinates
NEAR_M = 0.3


@dataclass(frozen=True)
class View:
    """Where and how a frame is seen.

    Attributes
    ----------
    K : (3, 3) float64 camera matrix of camera 2.
    t_m : (3,) float64, ``K^-1 P2[:, 3]``: camera 2's centre is at ``-t_m`` in the reference frame.
    R_cam_level : (3, 3) float64 attitude of the camera (level -> cam).
    width, height : image size, px.
    R_level_world : (3, 3) float64 and ``origin_world`` (3,): ``X_level = R_level_world @ (X_world - origin_world)``.
    """

    K: np.ndarray
    t_m: np.ndarray
    R_cam_level: np.ndarray
    width: int
    height: int
    R_level_world: np.ndarray
    origin_world: np.ndarray

    def level_to_cam(self, X_level: np.ndarray) -> np.ndarray:
        """(N, 3) level-frame points -> (N, 3) camera-2 frame points."""
        return (self.R_cam_level @ (np.asarray(X_level, np.float64) + self.t_m).T).T

    def world_to_level(self, X_world: np.ndarray) -> np.ndarray:
        """(N, 3) world points -> (N, 3) level-frame points."""
        return (self.R_level_world @ (np.asarray(X_world, np.float64) - self.origin_world).T).T

    @property
    def camera_centre_level(self) -> np.ndarray:
        """Camera 2's centre in the level frame, (3,) float64."""
        return -self.t_m


def clip_near(poly_cam: np.ndarray, near: float = NEAR_M) -> np.ndarray:
    """Clip a polygon (k, 3) in camera coordinates to ``z >= near`` (Sutherland-Hodgman, one plane)."""
    return clip_polygon(poly_cam, 2, near)


def clip_to_box(uv: np.ndarray, lo_u: float, lo_v: float, hi_u: float, hi_v: float) -> np.ndarray:
    """Clip a pixel polygon (k, 2) to the box ``[lo_u, hi_u] x [lo_v, hi_v]`` (Sutherland-Hodgman, four sides).

    A polygon cut at the near plane projects to vertices 1e5 px off the image; clamping them (as the fixed-point
    range needs) moved them and bent the edges that run into them: the road near the camera showed the sky
    through it on 32 of 40 frames. Cut at the box, the edges inside it stay where they are.
    """
    poly = np.asarray(uv, dtype=np.float64)
    for axis, bound, keep_above in ((0, lo_u, True), (0, hi_u, False), (1, lo_v, True), (1, hi_v, False)):
        if len(poly) == 0:
            break
        poly = clip_polygon(poly, axis, bound, keep_above)
    return poly


def _to_fixed(u: np.ndarray, v: np.ndarray, width: int, height: int, lim: float) -> np.ndarray | None:
    """A polygon's fixed-point vertices for cv2.fillPoly, cut to the guard band ``lim`` px around the image."""
    uv = np.stack([u, v], axis=1)
    if uv.min(axis=0).min() < -lim or uv[:, 0].max() > width + lim or uv[:, 1].max() > height + lim:
        uv = clip_to_box(uv, -lim, -lim, width + lim, height + lim)
        if len(uv) < 3:
            return None
    return np.round(uv * (1 << SHIFT)).astype(np.int32)


def project_polys(polys_level: list, view: View) -> list:
    """Project polygons (level frame) to fixed-point pixel arrays for cv2.fillPoly; drops empty ones.

    Returns
    -------
    list of (k, 2) int32, pixel coordinates times ``2**SHIFT``.
    """
    if not polys_level:
        return []
    sizes = [len(p) for p in polys_level]
    X = view.level_to_cam(np.concatenate(polys_level, axis=0))
    out = []
    start = 0
    K = view.K
    lim = 4.0 * max(view.width, view.height)
    for n in sizes:
        P = X[start : start + n]
        start += n
        z = P[:, 2]
        if z.max() < NEAR_M:
            continue
        if z.min() < NEAR_M:
            P = clip_near(P)
            if len(P) < 3:
                continue
            z = P[:, 2]
        u = K[0, 0] * P[:, 0] / z + K[0, 2]
        v = K[1, 1] * P[:, 1] / z + K[1, 2]
        if u.max() < 0 or v.max() < 0 or u.min() > view.width or v.min() > view.height:
            continue
        # Keep fixed-point coordinates in a safe range (very close polygons): cut, not clamped.
        fixed = _to_fixed(u, v, view.width, view.height, lim)
        if fixed is not None:
            out.append(fixed)
    return out


def visible_faces(group: Group, view: View) -> list:
    """Faces of a group in draw order with back faces removed; level-frame polygons."""
    c = view.camera_centre_level
    out = []
    for f in group.faces:
        if f.normal is not None and float(np.dot(f.normal, c - f.polys[0][0])) <= 0.0:
            continue
        out.append(f)
    return out


def sky(view: View, rng: np.random.Generator, top_bgr, horizon_bgr) -> np.ndarray:
    """A sky gradient from the horizon up, (H, W, 3) uint8; follows the tilted horizon."""
    H, W = view.height, view.width
    n_cam = view.R_cam_level @ np.array([0.0, 1.0, 0.0])
    line = np.linalg.solve(view.K.T, n_cam)
    line = line / np.hypot(line[0], line[1])
    if line[1] < 0:
        line = -line
    # The gradient is affine in (u, v): compute it on a coarse grid and upsample.
    step = 8
    u = np.arange(0, W + step, step, dtype=np.float32)
    v = np.arange(0, H + step, step, dtype=np.float32)
    d = (line[0] * u[None, :] + line[1] * v[:, None] + line[2]).astype(np.float32)  # < 0 above
    t = np.clip(-d / max(H * 0.8, 1.0), 0.0, 1.0)[..., None]
    top = np.asarray(top_bgr, np.float32)
    hor = np.asarray(horizon_bgr, np.float32)
    small = hor + (top - hor) * t
    small = np.round(small).astype(np.uint8)
    return np.ascontiguousarray(
        cv2.resize(small, (len(u) * step, len(v) * step), interpolation=cv2.INTER_LINEAR)[:H, :W]
    )


class Compiled:
    """Groups flattened into one vertex array, for one matrix product per frame.

    Parameters
    ----------
    groups : list of Group, all in one frame (world or level).
    """

    def __init__(self, groups: list) -> None:
        self.groups = groups
        chunks, faces = [], []
        self.group_range = []
        total = 0
        for gi, g in enumerate(groups):
            f0 = len(faces)
            for f in g.faces:
                if len(f.polys) == 1:
                    n = len(f.polys[0])
                    bounds = [(0, n)]
                else:
                    bounds, n = [], 0
                    for p in f.polys:
                        bounds.append((n, n + len(p)))
                        n += len(p)
                if n == 0:
                    continue
                chunks.extend(f.polys)
                colour = (int(f.colour[0]), int(f.colour[1]), int(f.colour[2]))
                faces.append((gi, total, total + n, bounds, colour, f.normal, f.radii))
                total += n
            self.group_range.append((f0, len(faces)))
        self.V = np.concatenate(chunks, axis=0) if chunks else np.zeros((0, 3))
        self.faces = faces
        self.N = np.array([np.full(3, np.nan) if f[5] is None else f[5] for f in faces]).reshape(-1, 3)
        self.first = np.array([f[1] for f in faces], dtype=np.int64)
        self.starts = self.first
        self.anchors = np.array([g.anchor for g in groups]).reshape(-1, 3)
        self.billboard = np.array([f[6] is not None for f in faces], dtype=bool)


def render(
    groups_level: list,
    view: View,
    background: np.ndarray,
    n_objects: int,
    after_ground=None,
    world: Compiled | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Draw groups over ``background`` by the painter's algorithm.

    Parameters
    ----------
    groups_level : list of Group in the level frame (objects, shadows, per-frame scenery).
    view : the camera.
    background : (H, W, 3) uint8, e.g. :func:`sky`; drawn over in place.
    n_objects : number of labelled objects (ids 1..n_objects).
    after_ground : optional callable ``f(image)`` applied after the ground layer (textures).
    world : optional :class:`Compiled` groups in the world frame (static scenery), moved by ``view``.

    Returns
    -------
    image : (H, W, 3) uint8 BGR.
    ids : (H, W) uint8 (or uint16 for more than 254 objects), the object id of each pixel, 0 scenery.
    """
    img = background
    ids = np.zeros((view.height, view.width), np.uint8 if n_objects < 255 else np.uint16)
    parts = []
    if world is not None:
        parts.append((world, True))
    parts.append((Compiled(groups_level), False))
    K = view.K
    c = view.camera_centre_level
    W, H = view.width, view.height
    lim = 4.0 * max(W, H)
    items = []  # (layer, sort key, part index, group index)
    prepared = []
    for pi, (comp, in_world) in enumerate(parts):
        if len(comp.faces) == 0:
            prepared.append(None)
            continue
        if in_world:
            R, o = view.R_level_world, view.origin_world
            XL = (comp.V - o) @ R.T
            NL = comp.N @ R.T
            AL = (comp.anchors - o) @ R.T
        else:
            XL, NL, AL = comp.V, comp.N, comp.anchors
        XC = (XL + view.t_m) @ view.R_cam_level.T
        z = XC[:, 2]
        zs = np.maximum(z, NEAR_M)
        u = K[0, 0] * XC[:, 0] / zs + K[0, 2]
        v = K[1, 1] * XC[:, 1] / zs + K[1, 2]
        uv = np.stack([np.clip(u, -lim, W + lim), np.clip(v, -lim, H + lim)], axis=1)
        fixed = np.round(uv * (1 << SHIFT)).astype(np.int32)
        clamped = (u < -lim) | (u > W + lim) | (v < -lim) | (v > H + lim)  # such polygons are cut at draw time
        st = comp.starts
        zmin = np.minimum.reduceat(z, st)
        zmax = np.maximum.reduceat(z, st)
        umin, umax = np.minimum.reduceat(u, st), np.maximum.reduceat(u, st)
        vmin, vmax = np.minimum.reduceat(v, st), np.maximum.reduceat(v, st)
        facing = np.einsum("ij,ij->i", NL, c - XL[comp.first])
        cull = ~np.isnan(NL[:, 0]) & (facing <= 0.0)
        off = (zmin >= NEAR_M) & ~comp.billboard & ((umax < 0) | (vmax < 0) | (umin > W) | (vmin > H))
        skip = cull | (zmax < NEAR_M) | off
        face_clamped = np.logical_or.reduceat(clamped, st)  # a face with a vertex past the guard band
        prepared.append((comp, XC, fixed, zmin, skip, u, v, clamped, face_clamped))
        for gi, g in enumerate(comp.groups):
            d = AL[gi] - c
            items.append((g.layer, 0.0 if g.layer == LAYER_GROUND else -float(d[0] ** 2 + d[2] ** 2), pi, gi))
    # Ground in build order (road before markings), then far and near layers far to near.
    items.sort(key=lambda it: (it[0], it[1]) if it[0] != LAYER_GROUND else (it[0], 0.0, it[2], it[3]))
    cam_view = _CAM_ONLY(view)
    ground_done = False
    for layer, _, pi, gi in items:
        if layer != LAYER_GROUND and not ground_done:
            ground_done = True
            if after_ground is not None:
                after_ground(img)
        comp, XC, fixed, zmin, skip, u_all, v_all, clamped, face_clamped = prepared[pi]
        f0, f1 = comp.group_range[gi]
        if f1 == f0:
            continue
        object_id = comp.groups[gi].object_id
        line_type = cv2.LINE_AA if layer == LAYER_FAR else cv2.LINE_8
        for fi in np.flatnonzero(~skip[f0:f1]) + f0:
            _, a, b, bounds, col, _, radii = comp.faces[fi]
            if radii is not None:
                P = XC[a]
                if P[2] < 1.0:
                    continue
                ang = np.arange(len(radii)) * (2 * np.pi / len(radii))
                u = K[0, 0] * (P[0] + radii * np.cos(ang)) / P[2] + K[0, 2]
                v = K[1, 1] * (P[1] + radii * np.sin(ang)) / P[2] + K[1, 2]
                pts = [np.round(np.stack([u, v], axis=1) * (1 << SHIFT)).astype(np.int32)]
            elif zmin[fi] < NEAR_M:
                pts = []
                for s0, s1 in bounds:
                    P = XC[a + s0 : a + s1]
                    if P[:, 2].min() >= NEAR_M:
                        pts += _face_poly(fixed, u_all, v_all, clamped, a + s0, a + s1, W, H, lim)
                    elif P[:, 2].max() >= NEAR_M:
                        pts += project_polys([P], cam_view)
            elif face_clamped[fi]:
                pts = [
                    p for s0, s1 in bounds for p in _face_poly(fixed, u_all, v_all, clamped, a + s0, a + s1, W, H, lim)
                ]
            else:
                pts = [fixed[a + s0 : a + s1] for s0, s1 in bounds]
            if not pts:
                continue
            cv2.fillPoly(img, pts, col, lineType=line_type, shift=SHIFT)
            if layer == LAYER_NEAR:
                cv2.fillPoly(ids, pts, int(object_id), lineType=cv2.LINE_8, shift=SHIFT)
    if not ground_done and after_ground is not None:
        after_ground(img)
    return img, ids


def _face_poly(fixed, u, v, clamped, i0: int, i1: int, width: int, height: int, lim: float) -> list:
    """The fixed-point polygon of vertices ``i0:i1`` (all in front of the camera), cut to the guard band."""
    if not clamped[i0:i1].any():
        return [fixed[i0:i1]]
    poly = _to_fixed(u[i0:i1], v[i0:i1], width, height, lim)
    return [] if poly is None else [poly]


def _CAM_ONLY(view: View) -> View:
    """A view whose level frame is the camera frame (for polygons already in camera coordinates)."""
    return View(view.K, np.zeros(3), np.eye(3), view.width, view.height, np.eye(3), np.zeros(3))


def object_silhouette(group: Group, view: View) -> tuple[list, tuple | None]:
    """Projected polygons of an object's camera-facing faces (what is drawn) and their unclipped bbox.

    Returns
    -------
    faces : list (one entry per drawn face) of lists of (k, 2) float64 pixel polygons; the polygons
        of one face are filled together (even-odd, as the renderer fills them).
    bbox : (left, top, right, bottom) px of every projected vertex (not clipped to the image), or None.
    """
    faces = visible_faces(group, view)
    polys = [p for f in faces for p in f.polys]
    if not polys:
        return [], None
    X = view.level_to_cam(np.concatenate(polys, axis=0))
    K = view.K
    out = []
    if X[:, 2].min() >= NEAR_M:
        uv = np.empty((len(X), 2))
        uv[:, 0] = K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2]
        uv[:, 1] = K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]
        start = 0
        for f in faces:
            fp = []
            for p in f.polys:
                fp.append(uv[start : start + len(p)])
                start += len(p)
            out.append(fp)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        return out, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    start = 0
    for f in faces:
        fp = []
        for p in f.polys:
            P = X[start : start + len(p)]
            start += len(p)
            if P[:, 2].min() < NEAR_M:
                P = clip_near(P)
                if len(P) < 3:
                    continue
            u = K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]
            v = K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]
            fp.append(np.stack([u, v], axis=1))
        if fp:
            out.append(fp)
    if not out:
        return [], None
    allp = np.concatenate([p for fp in out for p in fp])
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return out, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


__all__ = ["View", "Compiled", "render", "sky", "object_silhouette", "project_polys", "clip_near"]
