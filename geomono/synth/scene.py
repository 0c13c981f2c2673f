"""Scene model of the synthetic driving scenes: a road with its furniture, and the labelled objects.

Frames (``CONVENTIONS.md``): ``world`` has x right, y down, z along the road at its start, metres,
the road surface at ``y = 0`` where the road starts. ``level`` is the ego camera-0 frame with pitch
and roll to the local road plane removed: road normal along +y, road surface at ``y = cam_height_m``.

The static scene is a list of :class:`Group` in the world frame; objects (Cars, Pedestrians,
Cyclists) are :class:`SceneObject` with a KITTI box in the level frame, turned into faces by
:func:`object_groups`. Every face is a set of planar polygons with one colour, drawn by the
painter's algorithm in :mod:`geomono.synth.render`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Layers, drawn in this order. Ground faces lie on the road plane and never hide an object;
# far faces (buildings, background) stand behind everything on or beside the road.
LAYER_GROUND = 0
LAYER_FAR = 1
LAYER_NEAR = 2

CLASSES = ("Car", "Pedestrian", "Cyclist")

# Mean and std of KITTI's training-set box sizes (h, w, l) in metres, as tabulated for the
# dimension priors of SMOKE (Liu et al., 2020, Table / code `dim_ref`) and Deep3DBox.
DIM_STATS_M = {
    "Car": ((1.53, 1.63, 3.88), (0.14, 0.10, 0.43)),
    "Pedestrian": ((1.76, 0.66, 0.84), (0.11, 0.14, 0.23)),
    "Cyclist": ((1.74, 0.60, 1.76), (0.09, 0.12, 0.18)),
}

CAR_COLOURS_BGR = (
    (235, 235, 235),
    (200, 200, 205),
    (150, 150, 155),
    (90, 90, 95),
    (30, 30, 32),
    (40, 40, 170),
    (140, 60, 25),
    (40, 90, 40),
    (60, 140, 200),
    (120, 30, 30),
    (70, 100, 140),
    (180, 190, 200),
)


@dataclass
class Face:
    """Planar polygons of one colour.

    Attributes
    ----------
    polys : list of (k, 3) float64, vertices, metres, in the frame of the owning group.
    colour : (3,) float, BGR 0..255, already lit.
    normal : (3,) float64 or None, outward normal for back-face culling (None: always drawn).
    """

    polys: list
    colour: tuple
    normal: np.ndarray | None = None


@dataclass
class Group:
    """Faces drawn together, in list order, at one place of the painter's order.

    Attributes
    ----------
    layer : LAYER_GROUND, LAYER_FAR or LAYER_NEAR.
    faces : list of Face.
    anchor : (3,) float64, the point whose distance from the camera orders the group.
    object_id : index into the frame's objects + 1, or 0 for scenery.
    """

    layer: int
    faces: list
    anchor: np.ndarray
    object_id: int = 0


@dataclass(frozen=True)
class SceneObject:
    """A labelled object: a KITTI box in the level frame plus the look of its body.

    Attributes
    ----------
    type : "Car", "Pedestrian" or "Cyclist".
    dimensions : (h, w, l) metres.
    location : (x, y, z) bottom centre, level frame, metres.
    rotation_y : heading about the level y axis, radians.
    style : shape and colour parameters drawn once per object.
    """

    type: str
    dimensions: tuple
    location: tuple
    rotation_y: float
    style: dict = field(default_factory=dict, compare=False)


# ---------------------------------------------------------------------------------------------- helpers
def shade(colour, normal, sun_dir, ambient=0.55, diffuse=0.55) -> tuple:
    """Lambert shading of a BGR colour for a face with unit ``normal``; ``sun_dir`` points to the sun."""
    if normal is None:
        k = ambient + 0.5 * diffuse
    else:
        k = ambient + diffuse * max(0.0, float(np.dot(normal, sun_dir)))
    return tuple(float(min(255.0, c * k)) for c in colour)


def box_faces(x0, x1, y0, y1, z0, z1, colours, sun_dir, skip=()) -> list:
    """The 6 faces of an axis-aligned box (y down: ``y0 < y1``, ``y0`` the top), shaded.

    ``colours``: one BGR colour, or a dict from face name ("top", "bottom", "left", "right",
    "front", "back") to colour. Face names in the box's own axes: +x "front", -x "back",
    +z "left", -z "right" (KITTI boxes: length along x, width along z).
    """
    corners = {
        "top": ([[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]], (0, -1, 0)),
        "bottom": ([[x0, y1, z0], [x0, y1, z1], [x1, y1, z1], [x1, y1, z0]], (0, 1, 0)),
        "front": ([[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]], (1, 0, 0)),
        "back": ([[x0, y0, z0], [x0, y0, z1], [x0, y1, z1], [x0, y1, z0]], (-1, 0, 0)),
        "left": ([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]], (0, 0, 1)),
        "right": ([[x0, y0, z0], [x0, y1, z0], [x1, y1, z0], [x1, y0, z0]], (0, 0, -1)),
    }
    faces = []
    for name, (pts, n) in corners.items():
        if name in skip:
            continue
        c = colours[name] if isinstance(colours, dict) else colours
        n = np.array(n, dtype=np.float64)
        faces.append(Face([np.array(pts, dtype=np.float64)], shade(c, n, sun_dir), n))
    return faces


def disc(centre, axis_u, axis_v, radius, n=12) -> np.ndarray:
    """A regular n-gon, (n, 3) float64, in the plane spanned by unit vectors ``axis_u``, ``axis_v``."""
    a = np.linspace(0, 2 * math.pi, n, endpoint=False)
    return (
        np.asarray(centre, np.float64)
        + radius * np.cos(a)[:, None] * np.asarray(axis_u, np.float64)
        + radius * np.sin(a)[:, None] * np.asarray(axis_v, np.float64)
    )


def polygon_normal(poly: np.ndarray) -> np.ndarray:
    """Unit normal of a planar polygon by Newell's method (right-handed in vertex order)."""
    p = np.asarray(poly, np.float64)
    q = np.roll(p, -1, axis=0)
    n = np.array(
        [
            np.sum((p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2])),
            np.sum((p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0])),
            np.sum((p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1])),
        ]
    )
    return n / (np.linalg.norm(n) + 1e-12)


def outward(poly: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Normal of ``poly`` oriented away from the point ``inside``."""
    n = polygon_normal(poly)
    return -n if np.dot(n, poly.mean(axis=0) - inside) < 0 else n


# ---------------------------------------------------------------------------------------------- objects
def sample_dimensions(rng: np.random.Generator, cls: str) -> tuple:
    """``(h, w, l)`` metres drawn around KITTI's class means, clipped to plausible ranges."""
    mean, std = DIM_STATS_M[cls]
    d = rng.normal(mean, std)
    lo = {"Car": (1.3, 1.45, 3.2), "Pedestrian": (1.4, 0.45, 0.4), "Cyclist": (1.5, 0.45, 1.45)}[cls]
    hi = {"Car": (1.9, 1.95, 5.2), "Pedestrian": (2.0, 0.95, 1.2), "Cyclist": (1.95, 0.85, 2.0)}[cls]
    return tuple(float(v) for v in np.clip(d, lo, hi))


def sample_style(rng: np.random.Generator, cls: str) -> dict:
    """Shape and colour parameters of one object."""
    if cls == "Car":
        return {
            "colour": CAR_COLOURS_BGR[int(rng.integers(len(CAR_COLOURS_BGR)))],
            "body_frac": float(rng.uniform(0.46, 0.62)),
            "clearance_m": float(rng.uniform(0.14, 0.24)),
            "cab_start": float(rng.uniform(-0.42, -0.28)),
            "cab_end": float(rng.uniform(0.05, 0.25)),
            "rear_slope": float(rng.uniform(0.02, 0.2)),
            "front_slope": float(rng.uniform(0.12, 0.25)),
            "cab_width": float(rng.uniform(0.84, 0.94)),
            "wheel_r_m": float(rng.uniform(0.29, 0.36)),
            "glass": (float(rng.uniform(40, 80)), float(rng.uniform(35, 70)), float(rng.uniform(30, 60))),
        }
    colours = rng.integers(20, 230, size=(3, 3))
    return {
        "top": tuple(float(v) for v in colours[0]),
        "legs": tuple(float(v) for v in colours[1]),
        "bike": tuple(float(v) for v in colours[2]),
        "skin": (float(rng.uniform(60, 170)), float(rng.uniform(90, 180)), float(rng.uniform(130, 220))),
        "stride": float(rng.uniform(0.0, 1.0)),
    }


def _car_local(obj: SceneObject, sun_local: np.ndarray) -> list:
    """Car faces in the box's own axes (x along length, z along width, y down; bottom centre at 0)."""
    h, w, l = obj.dimensions
    s = obj.style
    hb = s["body_frac"] * h
    clr = s["clearance_m"]
    col = s["colour"]
    faces = []
    wheel_r = min(s["wheel_r_m"], hb * 0.8)
    wheel_x = l / 2 - max(0.55, 0.2 * l)
    wheels_left, wheels_right = [], []
    for xw in (wheel_x, -wheel_x):
        for zs, bucket in ((1, wheels_left), (-1, wheels_right)):
            centre = (xw, -wheel_r, zs * (w / 2))
            outer = disc(centre, (1, 0, 0), (0, 1, 0), wheel_r, 14)
            bucket.append(outer)
            bucket.append(disc(centre, (1, 0, 0), (0, 1, 0), wheel_r * 0.55, 10))
    tyre, rim = (22, 22, 24), (120, 120, 125)
    for bucket, n in ((wheels_left, (0, 0, 1.0)), (wheels_right, (0, 0, -1.0))):
        n = np.array(n)
        faces.append(Face(bucket[0::2], shade(tyre, n, sun_local), n))
        faces.append(Face(bucket[1::2], shade(rim, n, sun_local), n))
    # Body: a box from the clearance to hb; its bottom face is dark (shadowed underbody).
    body = box_faces(
        -l / 2,
        l / 2,
        -hb,
        -clr,
        -w / 2,
        w / 2,
        {**dict.fromkeys(("top", "front", "back", "left", "right"), col), "bottom": (15, 15, 15)},
        sun_local,
    )
    # Wheels are drawn after the body (they stick out by a few millimetres).
    faces = body + faces
    # Lights and a plate on the front and back faces.
    lz = w / 2 - 0.22
    for xs, light in ((1, (200, 230, 240)), (-1, (30, 30, 170))):
        x = xs * (l / 2)
        n = np.array([xs, 0.0, 0.0])
        top, bot = -hb + 0.06, -hb + 0.22
        lights = [
            np.array([[x, top, zc - 0.13], [x, top, zc + 0.13], [x, bot, zc + 0.13], [x, bot, zc - 0.13]])
            for zc in (lz, -lz)
        ]
        faces.append(Face(lights, shade(light, n, sun_local, ambient=0.9, diffuse=0.2), n))
        plate = np.array(
            [[x, -clr - 0.15, -0.26], [x, -clr - 0.15, 0.26], [x, -clr - 0.04, 0.26], [x, -clr - 0.04, -0.26]]
        )
        faces.append(Face([plate], shade((220, 220, 220), n, sun_local), n))
    # Cabin (greenhouse): a frustum from hb to h, windows on its sides and ends, roof in body colour.
    c0, c1 = s["cab_start"] * l, s["cab_end"] * l
    t0, t1 = c0 + s["rear_slope"] * l, c1 - s["front_slope"] * l
    if t1 - t0 < 0.4:
        t0, t1 = (c0 + c1) / 2 - 0.2, (c0 + c1) / 2 + 0.2
    wb, wt = s["cab_width"] * w / 2, s["cab_width"] * w / 2 - 0.12
    b = [(c0, -hb, -wb), (c1, -hb, -wb), (c1, -hb, wb), (c0, -hb, wb)]
    t = [(t0, -h, -wt), (t1, -h, -wt), (t1, -h, wt), (t0, -h, wt)]
    b, t = np.array(b, np.float64), np.array(t, np.float64)
    inside = np.array([(c0 + c1) / 2, -(hb + h) / 2, 0.0])
    glass = s["glass"]
    for idx, colr in (((0, 1, 2, 3), col),):
        poly = t[list(idx)]
        n = outward(poly, inside)
        faces.append(Face([poly], shade(colr, n, sun_local), n))
    for i0, i1 in ((0, 1), (1, 2), (2, 3), (3, 0)):
        poly = np.array([b[i0], b[i1], t[i1], t[i0]])
        n = outward(poly, inside)
        faces.append(Face([poly], shade(col, n, sun_local), n))
        # The window is the face shrunk towards its centre, slightly outside it.
        centre = poly.mean(axis=0)
        win = centre + 0.82 * (poly - centre) + 0.004 * n
        faces.append(Face([win], shade(glass, n, sun_local, ambient=0.8, diffuse=0.3), n))
    return faces


def _person_local(obj: SceneObject, sun_local: np.ndarray, bike: bool) -> list:
    """Pedestrian or cyclist faces in the box's own axes (x along length, z along width, y down)."""
    h, w, l = obj.dimensions
    s = obj.style
    faces = []
    if bike:
        r = min(0.34, 0.27 * l)
        xw = l / 2 - r
        rings = []
        for x in (xw, -xw):
            rings.append(disc((x, -r, 0.0), (1, 0, 0), (0, 1, 0), r, 16))
            rings.append(disc((x, -r, 0.0), (1, 0, 0), (0, 1, 0), r * 0.86, 16))
        faces.append(Face(rings, shade((25, 25, 25), None, sun_local), None))
        bar = 0.03
        frame = [
            np.array(
                [[-xw, -r, bar], [0.05, -r - 0.35, bar], [0.05, -r - 0.35 + 2 * bar, -bar], [-xw, -r + 2 * bar, -bar]]
            ),
            np.array(
                [[0.05, -r - 0.35, bar], [xw, -r, bar], [xw, -r + 2 * bar, -bar], [0.05, -r - 0.35 + 2 * bar, -bar]]
            ),
            np.array([[xw - 0.1, -r - 0.5, 0], [xw, -r, 0], [xw + 0.02, -r, 0], [xw - 0.08, -r - 0.5, 0]]),
        ]
        faces.append(Face(frame, shade(s["bike"], None, sun_local), None))
        seat_y = -(r + 0.55)
        torso_x0, torso_x1 = -0.25, 0.05
        torso = box_faces(torso_x0, torso_x1 + 0.1, -0.82 * h, seat_y, -w * 0.3, w * 0.3, s["top"], sun_local)
        legs = box_faces(-0.1, 0.15, seat_y, -r + 0.05, -w * 0.22, w * 0.22, s["legs"], sun_local)
        arm = [
            np.array(
                [
                    [torso_x1, -0.78 * h, -w * 0.3],
                    [xw - 0.05, -r - 0.55, -w * 0.3],
                    [xw - 0.05, -r - 0.48, -w * 0.3],
                    [torso_x1, -0.7 * h, -w * 0.3],
                ]
            )
        ]
        arm.append(arm[0] * np.array([1, 1, -1]))
        faces += legs + torso + [Face(arm, shade(s["top"], None, sun_local), None)]
        head = box_faces(-0.2, 0.05, -h, -0.84 * h, -0.12, 0.12, s["skin"], sun_local)
        faces += head
        return faces
    # Pedestrian: two legs (in stride), torso, arms, head.
    stride = s["stride"] * max(0.0, min(0.3 * l, l / 2 - 0.09))
    leg_top = -0.48 * h
    lw = min(0.12, w * 0.2)
    for xs, zs in ((1, 1), (-1, -1)):
        x = xs * stride
        faces += box_faces(
            x - 0.08,
            x + 0.08,
            leg_top,
            0.0,
            zs * 0.02 + (-lw if zs < 0 else 0),
            zs * 0.02 + (lw if zs > 0 else 0),
            s["legs"],
            sun_local,
        )
    tw = min(0.22, w / 2 - 0.085)
    faces += box_faces(-0.12, 0.12, -0.82 * h, leg_top, -tw, tw, s["top"], sun_local)
    for zs in (1, -1):
        z0, z1 = sorted((zs * tw, zs * (tw + 0.08)))
        faces += box_faces(
            -0.06 - 0.5 * stride * zs, 0.06 - 0.5 * stride * zs, -0.8 * h, -0.5 * h, z0, z1, s["top"], sun_local
        )
    faces += box_faces(-0.1, 0.1, -h, -0.83 * h, -0.09, 0.09, s["skin"], sun_local)
    return faces


def object_groups(obj: SceneObject, object_id: int, sun_level: np.ndarray) -> Group:
    """The faces of an object, in the level frame, as one group with its object id."""
    ry = obj.rotation_y
    c, s = math.cos(ry), math.sin(ry)
    R = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # Ry: box axes -> level, as boxes.box_corners
    loc = np.asarray(obj.location, np.float64)
    sun_local = R.T @ sun_level
    if obj.type == "Car":
        local = _car_local(obj, sun_local)
    else:
        local = _person_local(obj, sun_local, bike=obj.type == "Cyclist")
    faces = [
        Face([(R @ p.T).T + loc for p in f.polys], f.colour, None if f.normal is None else R @ f.normal) for f in local
    ]
    return Group(LAYER_NEAR, faces, loc.copy(), object_id)
