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
    out = []
    k = len(poly_cam)
    for i in range(k):
        a, b = poly_cam[i], poly_cam[(i + 1) % k]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            f = (near - a[2]) / (b[2] - a[2])
            out.append(a + f * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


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
        # Keep fixed-point coordinates in a safe range (very close polygons).
        u = np.clip(u, -lim, view.width + lim)
        v = np.clip(v, -lim, view.height + lim)
        out.append(np.round(np.stack([u, v], axis=1) * (1 << SHIFT)).astype(np.int32))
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


def to_level(groups: list, view: View) -> list:
    """World-frame groups -> level-frame groups (a new list; faces re-expressed)."""
    from geomono.synth.scene import Face

    R, o = view.R_level_world, view.origin_world
    out = []
    for g in groups:
        faces = [
            Face([(R @ (p - o).T).T for p in f.polys], f.colour, None if f.normal is None else R @ f.normal)
            for f in g.faces
        ]
        out.append(Group(g.layer, faces, R @ (g.anchor - o), g.object_id))
    return out


def draw_order(groups: list, view: View) -> list:
    """Groups in painter's order: by layer, then far to near within the far and near layers."""
    c = view.camera_centre_level

    def key(g: Group):
        if g.layer == LAYER_GROUND:
            return (LAYER_GROUND, 0.0)
        d = g.anchor - c
        return (g.layer, -float(d[0] ** 2 + d[2] ** 2))

    ground = [g for g in groups if g.layer == LAYER_GROUND]  # keep build order (road before markings)
    rest = sorted((g for g in groups if g.layer != LAYER_GROUND), key=key)
    return ground + rest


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
    img = cv2.resize(small, (len(u) * step, len(v) * step), interpolation=cv2.INTER_LINEAR)[:H, :W]
    return img.astype(np.uint8)


class Compiled:
    """Groups flattened into one vertex array, for one matrix product per frame.

    Parameters
    ----------
    groups : list of Group, all in one frame (world or level).
    """

    def __init__(self, groups: list) -> None:
        self.groups = groups
        chunks, faces = [], []
        total = 0
        for gi, g in enumerate(groups):
            for f in g.faces:
                sizes = [len(p) for p in f.polys]
                n = sum(sizes)
                if n == 0:
                    continue
                chunks.extend(f.polys)
                faces.append((gi, total, total + n, np.cumsum(sizes)[:-1], f.colour, f.normal))
                total += n
        self.V = np.concatenate(chunks, axis=0) if chunks else np.zeros((0, 3))
        self.faces = faces
        self.N = np.array([np.full(3, np.nan) if f[5] is None else f[5] for f in faces]).reshape(-1, 3)
        self.first = np.array([f[1] for f in faces], dtype=np.int64)
        self.starts = self.first
        self.anchors = np.array([g.anchor for g in groups]).reshape(-1, 3)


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
        st = comp.starts
        zmin = np.minimum.reduceat(z, st)
        zmax = np.maximum.reduceat(z, st)
        umin, umax = np.minimum.reduceat(u, st), np.maximum.reduceat(u, st)
        vmin, vmax = np.minimum.reduceat(v, st), np.maximum.reduceat(v, st)
        facing = np.einsum("ij,ij->i", NL, c - XL[comp.first])
        cull = ~np.isnan(NL[:, 0]) & (facing <= 0.0)
        off = (zmin >= NEAR_M) & ((umax < 0) | (vmax < 0) | (umin > W) | (vmin > H))
        skip = cull | (zmax < NEAR_M) | off
        prepared.append((comp, XC, fixed, zmin, skip))
        for gi, g in enumerate(comp.groups):
            d = AL[gi] - c
            items.append((g.layer, 0.0 if g.layer == LAYER_GROUND else -float(d[0] ** 2 + d[2] ** 2), pi, gi))
    # Ground in build order (road before markings), then far and near layers far to near.
    items.sort(key=lambda it: (it[0], it[1]) if it[0] != LAYER_GROUND else (it[0], 0.0, it[2], it[3]))
    group_faces = {}
    for pi, prep in enumerate(prepared):
        if prep is None:
            continue
        for fi, f in enumerate(prep[0].faces):
            group_faces.setdefault((pi, f[0]), []).append(fi)
    ground_done = False
    for layer, _, pi, gi in items:
        if layer != LAYER_GROUND and not ground_done:
            ground_done = True
            if after_ground is not None:
                after_ground(img)
        comp, XC, fixed, zmin, skip = prepared[pi]
        g = comp.groups[gi]
        for fi in group_faces.get((pi, gi), ()):
            if skip[fi]:
                continue
            _, a, b, cuts, colour, _ = comp.faces[fi]
            if zmin[fi] < NEAR_M:
                pts = project_polys([XC[a:b][s:e] for s, e in zip((0, *cuts), (*cuts, b - a))], _CAM_ONLY(view))
            else:
                pts = np.split(fixed[a:b], cuts)
            if not pts:
                continue
            col = (int(colour[0]), int(colour[1]), int(colour[2]))
            cv2.fillPoly(img, pts, col, lineType=cv2.LINE_AA if layer == LAYER_FAR else cv2.LINE_8, shift=SHIFT)
            if layer == LAYER_NEAR:
                cv2.fillPoly(ids, pts, int(g.object_id), lineType=cv2.LINE_8, shift=SHIFT)
    if not ground_done and after_ground is not None:
        after_ground(img)
    return img, ids


def _CAM_ONLY(view: View) -> View:
    """A view whose level frame is the camera frame (for polygons already in camera coordinates)."""
    return View(view.K, np.zeros(3), np.eye(3), view.width, view.height, np.eye(3), np.zeros(3))


def object_silhouette(group: Group, view: View) -> tuple[list, tuple | None]:
    """Projected polygons of an object (all faces, culled ones included) and their unclipped bbox.

    Returns
    -------
    pts : list of (k, 2) float64 pixel polygons.
    bbox : (left, top, right, bottom) px of every projected vertex (not clipped to the image), or None.
    """
    polys = [p for f in group.faces for p in f.polys]
    X = view.level_to_cam(np.concatenate(polys, axis=0))
    out = []
    start = 0
    K = view.K
    for p in polys:
        P = X[start : start + len(p)]
        start += len(p)
        if P[:, 2].min() < NEAR_M:
            P = clip_near(P)
            if len(P) < 3:
                continue
        u = K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]
        v = K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]
        out.append(np.stack([u, v], axis=1))
    if not out:
        return [], None
    allp = np.concatenate(out)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return out, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


__all__ = ["View", "render", "sky", "object_silhouette", "to_level", "draw_order", "LAYER_NEAR", "LAYER_FAR"]
