"""The static world of a synthetic drive, in the ``world`` frame.

A road along a centreline, markings, curbs, sidewalks, buildings with windows, poles, signs,
trees and a far background.

Road coordinates ``(s, x, height)``: arc length along the centreline, lateral offset (right
positive) and height above the road, metres. :class:`Road` maps them to world points (y down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geomono.synth.scene import LAYER_FAR, LAYER_GROUND, LAYER_NEAR, Face, Group, box_faces, disc, shade


@dataclass(frozen=True)
class Road:
    """A road centreline sampled every ``ds_m`` metres.

    Attributes
    ----------
    s_m : (N,) float64 arc length, metres.
    centre_world : (N, 3) float64 road-surface centre, world frame.
    yaw_rad : (N,) float64 heading (0 along +z; positive turns to +x).
    grade_rad : (N,) float64 slope angle (positive climbs).
    lanes_x_m : (L,) float64 lane centres (lateral), ego lane at 0.
    lane_dirs : (L,) int, +1 traffic along +s, -1 against.
    road_left_m, road_right_m : lateral road edges (curbs), metres.
    """

    s_m: np.ndarray
    centre_world: np.ndarray
    yaw_rad: np.ndarray
    grade_rad: np.ndarray
    lanes_x_m: np.ndarray
    lane_dirs: np.ndarray
    road_left_m: float
    road_right_m: float
    parking_left: bool
    parking_right: bool
    sidewalk_m: tuple
    curb_m: float

    @property
    def length_m(self) -> float:
        """Length of the sampled centreline, metres."""
        return float(self.s_m[-1])

    def _interp(self, s):
        s = np.clip(np.asarray(s, np.float64), self.s_m[0], self.s_m[-1])
        c = np.stack([np.interp(s, self.s_m, self.centre_world[:, k]) for k in range(3)], axis=-1)
        return c, np.interp(s, self.s_m, self.yaw_rad), np.interp(s, self.s_m, self.grade_rad)

    def point(self, s, x, height=0.0) -> np.ndarray:
        """World points of road coordinates (broadcast), (..., 3) float64."""
        s, x, height = np.broadcast_arrays(
            np.asarray(s, np.float64), np.asarray(x, np.float64), np.asarray(height, np.float64)
        )
        c, yaw, _ = self._interp(s)
        right = np.stack([np.cos(yaw), np.zeros_like(yaw), -np.sin(yaw)], axis=-1)
        return c + x[..., None] * right - height[..., None] * np.array([0.0, 1.0, 0.0])

    def frame(self, s: float) -> np.ndarray:
        """``R_world_road`` at ``s``: columns right, down (road normal), forward; (3, 3) float64."""
        _, yaw, grade = self._interp(s)
        yaw, grade = float(yaw), float(grade)
        right = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
        fwd = np.array([math.sin(yaw) * math.cos(grade), -math.sin(grade), math.cos(yaw) * math.cos(grade)])
        down = np.cross(fwd, right)
        return np.stack([right, down, fwd], axis=1)


def make_road(rng: np.random.Generator, length_m: float, curvy: bool, hilly: bool, ds_m: float = 1.0) -> Road:
    """A random road: lanes, parking strips, sidewalks; curves and grade changes when asked."""
    n = int(math.ceil(length_m / ds_m)) + 1
    s = np.arange(n) * ds_m
    curv = np.zeros(n)
    grade = np.zeros(n)
    if curvy:
        # Piecewise-constant curvature (radius >= 250 m), smoothed into clothoid-like transitions.
        pos = 0.0
        while pos < length_m:
            seg = rng.uniform(60, 200)
            k = rng.choice([0.0, 1.0, -1.0], p=[0.4, 0.3, 0.3]) / rng.uniform(250, 900)
            curv[(s >= pos) & (s < pos + seg)] = k
            pos += seg
        curv = np.convolve(curv, np.ones(31) / 31, mode="same")
    if hilly:
        pos = 0.0
        while pos < length_m:
            seg = rng.uniform(80, 250)
            grade[(s >= pos) & (s < pos + seg)] = rng.normal(0.0, 0.025)
            pos += seg
        grade = np.convolve(np.pad(grade, 40, mode="edge"), np.ones(81) / 81, mode="valid")
    yaw = np.concatenate([[0.0], np.cumsum(curv[:-1]) * ds_m])
    fwd = np.stack([np.sin(yaw) * np.cos(grade), -np.sin(grade), np.cos(yaw) * np.cos(grade)], axis=1)
    centre = np.concatenate([[np.zeros(3)], np.cumsum(fwd[:-1] * ds_m, axis=0)])
    n_lanes = int(rng.integers(2, 5))
    lane_w = float(rng.uniform(3.2, 3.8))
    ego_lane = int(rng.integers(0, n_lanes))
    lanes = (np.arange(n_lanes) - ego_lane) * lane_w
    two_way = n_lanes >= 2 and rng.random() < 0.7
    n_back = int(rng.integers(1, n_lanes)) if two_way else 0
    dirs = np.array([-1] * n_back + [1] * (n_lanes - n_back))
    if two_way and ego_lane < n_back:
        dirs = np.ones(n_lanes, int)
    park_l, park_r = bool(rng.random() < 0.4), bool(rng.random() < 0.6)
    left = lanes[0] - lane_w / 2 - (2.3 if park_l else 0.3)
    right = lanes[-1] + lane_w / 2 + (2.3 if park_r else 0.3)
    return Road(
        s,
        centre,
        yaw,
        grade,
        lanes,
        dirs,
        float(left),
        float(right),
        park_l,
        park_r,
        (float(rng.uniform(1.8, 4.5)), float(rng.uniform(1.8, 4.5))),
        float(rng.uniform(0.1, 0.18)),
    )


def _ribbon(road: Road, s0: float, s1: float, x0: float, x1: float, height: float, step: float) -> list:
    """Quads covering ``[s0, s1] x [x0, x1]`` at ``height``, (4, 3) arrays, world frame."""
    ss = np.arange(s0, s1 + 1e-9, step)
    if ss[-1] < s1:
        ss = np.append(ss, s1)
    a, b = road.point(ss, x0, height), road.point(ss, x1, height)
    return [np.array([a[i], b[i], b[i + 1], a[i + 1]]) for i in range(len(ss) - 1)]


def _wall(road: Road, s0, s1, x, h0, h1, step) -> list:
    """Vertical quads along the road at lateral ``x`` from height h0 to h1."""
    ss = np.arange(s0, s1 + 1e-9, step)
    if ss[-1] < s1:
        ss = np.append(ss, s1)
    lo, hi = road.point(ss, x, h0), road.point(ss, x, h1)
    return [np.array([lo[i], lo[i + 1], hi[i + 1], hi[i]]) for i in range(len(ss) - 1)]


def _jitter(rng, colour, amount=18.0) -> tuple:
    """A colour varied in brightness by ``amount`` and in hue by a third of it (BGR 0..255)."""
    common = rng.normal(0, amount)
    return tuple(float(np.clip(c + common + rng.normal(0, amount / 3), 0, 255)) for c in colour)


def build_world(rng: np.random.Generator, road: Road, sun_world: np.ndarray, s_range: tuple) -> list:
    """Static scenery over ``s_range`` (metres of arc length) as a list of :class:`Group` (world frame)."""
    s0, s1 = s_range
    groups: list[Group] = []
    step = 4.0
    up = np.array([0.0, -1.0, 0.0])

    def ground(polys, colour):
        groups.append(Group(LAYER_GROUND, [Face(polys, shade(colour, up, sun_world), None)], np.zeros(3)))

    asphalt = _jitter(rng, (95, 95, 98), 20)
    pave = _jitter(rng, (150, 155, 160), 25)
    verge = _jitter(rng, rng.choice([(60, 120, 90), (70, 110, 120), (110, 130, 140)]), 15)
    sw_l, sw_r = road.sidewalk_m
    curb = road.curb_m
    L, R = road.road_left_m, road.road_right_m
    far = 60.0
    ground(_ribbon(road, s0, s1, -far, L - sw_l, curb, 20.0) + _ribbon(road, s0, s1, R + sw_r, far, curb, 20.0), verge)
    ground(_ribbon(road, s0, s1, L - sw_l, L, curb, step) + _ribbon(road, s0, s1, R, R + sw_r, curb, step), pave)
    ground(_ribbon(road, s0, s1, L, R, 0.0, step), asphalt)
    # Road wear: patches of darker or lighter asphalt, and cracks.
    patches = []
    for _ in range(int(rng.integers(3, 12))):
        ps = rng.uniform(s0, s1)
        px = rng.uniform(L, R)
        patches += _ribbon(road, ps, ps + rng.uniform(1, 8), px, min(R, px + rng.uniform(0.5, 3)), 0.0, 8.0)
    ground(patches, _jitter(rng, asphalt, 12))
    # Markings: solid edge lines, dashed lane lines, a solid or double centre line on two-way roads.
    white = _jitter(rng, (225, 228, 230), 8)
    lw = float(rng.uniform(0.12, 0.2))
    lanes, dirs = road.lanes_x_m, road.lane_dirs
    lane_w = float(lanes[1] - lanes[0]) if len(lanes) > 1 else 3.5
    solid, dashed = [], []
    solid += _ribbon(road, s0, s1, lanes[0] - lane_w / 2 - lw / 2, lanes[0] - lane_w / 2 + lw / 2, 0.0, step)
    solid += _ribbon(road, s0, s1, lanes[-1] + lane_w / 2 - lw / 2, lanes[-1] + lane_w / 2 + lw / 2, 0.0, step)
    dash_len, period = float(rng.choice([3.0, 4.5, 6.0])), float(rng.choice([9.0, 12.0]))
    phase = float(rng.uniform(0, period))
    for i in range(len(lanes) - 1):
        xm = (lanes[i] + lanes[i + 1]) / 2
        if dirs[i] != dirs[i + 1]:
            for off in (0.0,) if rng.random() < 0.5 else (-0.12 - lw / 2, 0.12 + lw / 2):
                solid += _ribbon(road, s0, s1, xm + off - lw / 2, xm + off + lw / 2, 0.0, step)
            continue
        ds = s0 + phase - period
        while ds < s1:
            a, b = max(ds, s0), min(ds + dash_len, s1)
            if b > a:
                solid_part = _ribbon(road, a, b, xm - lw / 2, xm + lw / 2, 0.0, 8.0)
                dashed += solid_part
            ds += period
    ground(solid + dashed, white)
    # Curb faces (towards the road).
    curb_col = _jitter(rng, (170, 172, 175), 15)
    cl = _wall(road, s0, s1, L, 0.0, curb, step)
    cr = _wall(road, s0, s1, R, 0.0, curb, step)
    groups.append(
        Group(
            LAYER_GROUND,
            [
                Face(cl, shade(curb_col, np.array([1.0, 0, 0]), sun_world), None),
                Face(cr, shade(curb_col, np.array([-1.0, 0, 0]), sun_world), None),
            ],
            np.zeros(3),
        )
    )
    kind = rng.choice(["urban", "residential", "rural"], p=[0.5, 0.35, 0.15])
    for side in (-1, 1):
        edge = (L - sw_l) if side < 0 else (R + sw_r)
        _buildings(rng, road, groups, side, edge, s0, s1, sun_world, kind, curb)
        _furniture(rng, road, groups, side, (L if side < 0 else R), s0, s1, sun_world, curb)
    _background(rng, road, groups, s0, s1, sun_world)
    return groups


def _buildings(rng, road, groups, side, edge, s0, s1, sun, kind, base_h):
    pos = s0 - rng.uniform(0, 10)
    palette = [(170, 190, 210), (120, 130, 140), (60, 80, 150), (200, 205, 210), (110, 150, 190), (90, 95, 100)]
    while pos < s1:
        if kind == "rural":
            length = rng.uniform(10, 40)
            if rng.random() < 0.6:
                _tree_row(rng, road, groups, side, edge + rng.uniform(1, 6), pos, pos + length, sun)
            pos += length + rng.uniform(0, 20)
            continue
        length = rng.uniform(8, 30) if kind == "urban" else rng.uniform(7, 14)
        height = rng.uniform(6, 24) if kind == "urban" else rng.uniform(4, 8)
        setback = rng.uniform(0, 1.5) if kind == "urban" else rng.uniform(2, 8)
        depth = rng.uniform(8, 15)
        xf = edge + side * setback
        xb = xf + side * depth
        a, b = pos, pos + length
        colour = _jitter(rng, palette[int(rng.integers(len(palette)))], 20)
        yaw = float(np.interp((a + b) / 2, road.s_m, road.yaw_rad))
        Ry = np.array([[math.cos(yaw), 0, math.sin(yaw)], [0, 1, 0], [-math.sin(yaw), 0, math.cos(yaw)]])
        nw = Ry @ np.array([-side, 0.0, 0.0])
        # Quads in road coordinates (s, x, height); converted to world points in one call below.
        front = [(a, xf, base_h), (b, xf, base_h), (b, xf, height), (a, xf, height)]
        end_a = [(a, xf, base_h), (a, xb, base_h), (a, xb, height), (a, xf, height)]
        end_b = [(b, xf, base_h), (b, xb, base_h), (b, xb, height), (b, xf, height)]
        floor_h = rng.uniform(2.8, 3.5)
        bay = rng.uniform(2.2, 3.6)
        win_w, win_h = bay * rng.uniform(0.35, 0.65), floor_h * rng.uniform(0.35, 0.55)
        glass = _jitter(rng, (70, 60, 50), 20)
        frame_col = _jitter(rng, colour, 30)
        n_bays = max(1, int((length - 1.0) // bay))
        margin = (length - n_bays * bay) / 2
        n_floors = max(1, int((height - 1.0) // floor_h))
        wins, frames = [], []
        xw, xs = xf - side * 0.02, xf - side * 0.01
        for f in range(n_floors):
            h0 = base_h + f * floor_h + floor_h * 0.35
            for k in range(n_bays):
                sc = a + margin + (k + 0.5) * bay
                if f == 0 and k == n_bays // 2 and rng.random() < 0.5:
                    frames.append(
                        [
                            (sc - 0.6, xs, base_h),
                            (sc + 0.6, xs, base_h),
                            (sc + 0.6, xs, base_h + 2.3),
                            (sc - 0.6, xs, base_h + 2.3),
                        ]
                    )
                    continue
                wins.append(
                    [
                        (sc - win_w / 2, xw, h0),
                        (sc + win_w / 2, xw, h0),
                        (sc + win_w / 2, xw, h0 + win_h),
                        (sc - win_w / 2, xw, h0 + win_h),
                    ]
                )
                fw, fh = win_w * 0.08, 0.1
                frames.append(
                    [
                        (sc - win_w / 2 - fw, xs, h0 - fh),
                        (sc + win_w / 2 + fw, xs, h0 - fh),
                        (sc + win_w / 2 + fw, xs, h0 + win_h + fh * 0.8),
                        (sc - win_w / 2 - fw, xs, h0 + win_h + fh * 0.8),
                    ]
                )
        band = [
            (a, xf - side * 0.03, height - 0.5),
            (b, xf - side * 0.03, height - 0.5),
            (b, xf - side * 0.03, height),
            (a, xf - side * 0.03, height),
        ]
        quads = np.array([front, end_a, end_b, band] + frames + wins, dtype=np.float64)
        world = road.point(quads[..., 0], quads[..., 1], quads[..., 2])
        faces = [
            Face([world[1]], shade(colour, Ry @ np.array([0.0, 0.0, -1.0]), sun), Ry @ np.array([0.0, 0.0, -1.0])),
            Face([world[2]], shade(colour, Ry @ np.array([0.0, 0.0, 1.0]), sun), Ry @ np.array([0.0, 0.0, 1.0])),
            Face([world[0]], shade(colour, nw, sun), nw),
        ]
        nf = len(frames)
        if nf:
            faces.append(Face(list(world[4 : 4 + nf]), shade(frame_col, nw, sun), nw))
        if wins:
            faces.append(Face(list(world[4 + nf :]), shade(glass, nw, sun, ambient=0.8, diffuse=0.2), nw))
        faces.append(Face([world[3]], shade(_jitter(rng, colour, 35), nw, sun), nw))
        groups.append(Group(LAYER_FAR, faces, road.point((a + b) / 2, xf, 0.0)))
        pos = b + (rng.uniform(0, 1) if rng.random() < 0.6 else rng.uniform(3, 12))


def up_vec() -> np.ndarray:
    """World up (y is down)."""
    return np.array([0.0, -1.0, 0.0])


def _tree(rng, road, s, x, sun, scale=1.0) -> Group:
    base = road.point(s, x, 0.0)
    trunk_h = rng.uniform(1.5, 3.5) * scale
    r = rng.uniform(1.2, 3.0) * scale
    trunk_w = rng.uniform(0.12, 0.25) * scale
    brown = _jitter(rng, (40, 60, 85), 10)
    faces = []
    faces += [
        Face([p + base for p in f.polys], f.colour, f.normal)
        for f in box_faces(-trunk_w, trunk_w, -trunk_h - r * 0.5, 0.0, -trunk_w, trunk_w, brown, sun)
    ]
    green = _jitter(rng, (50, 110, 70), 18)
    centre = base + np.array([0.0, -(trunk_h + r * 0.8), 0.0])
    blobs = []
    for ang in (0.0, math.pi / 3, 2 * math.pi / 3):
        u = np.array([math.cos(ang), 0.0, math.sin(ang)])
        pts = disc(centre, u, (0, 1, 0), r, 14)
        jitter = rng.uniform(0.75, 1.1, size=(14, 1))
        blobs.append(centre + (pts - centre) * jitter)
    faces.append(Face(blobs, shade(green, None, sun), None))
    dark = [centre + (b - centre) * 0.6 + np.array([0, 0.3 * r, 0]) for b in blobs[:1]]
    faces.append(Face(dark, shade(_jitter(rng, green, 10), None, sun, ambient=0.4), None))
    return Group(LAYER_NEAR, faces, base)


def _tree_row(rng, road, groups, side, x, a, b, sun):
    pos = a
    while pos < b:
        groups.append(_tree(rng, road, pos, x + side * rng.uniform(0, 4), sun, scale=rng.uniform(0.8, 1.6)))
        pos += rng.uniform(4, 12)


def _furniture(rng, road, groups, side, curb_x, s0, s1, sun, curb_h):
    """Street lamps, sign posts and trees on the sidewalk near the curb."""
    grey = _jitter(rng, (110, 110, 115), 15)
    lamp_gap = rng.uniform(20, 45)
    pos = s0 + rng.uniform(0, lamp_gap)
    while pos < s1:
        x = curb_x + side * rng.uniform(0.4, 0.9)
        base = road.point(pos, x, curb_h)
        hgt = rng.uniform(5.5, 9.0)
        w = 0.08
        faces = [
            Face([p + base for p in f.polys], f.colour, f.normal) for f in box_faces(-w, w, -hgt, 0.0, -w, w, grey, sun)
        ]
        arm_len = rng.uniform(1.0, 2.5)
        arm = (
            np.array(
                [
                    [0, -hgt, 0],
                    [-side * arm_len, -hgt - 0.05, 0],
                    [-side * arm_len, -hgt + 0.15, 0],
                    [0, -hgt + 0.2, 0],
                ],
                dtype=np.float64,
            )
            + base
        )
        faces.append(Face([arm], shade(grey, None, sun), None))
        groups.append(Group(LAYER_NEAR, faces, base))
        pos += lamp_gap * rng.uniform(0.8, 1.2)
    pos = s0 + rng.uniform(0, 40)
    while pos < s1:
        x = curb_x + side * rng.uniform(0.3, 1.2)
        base = road.point(pos, x, curb_h)
        hgt = rng.uniform(2.0, 3.2)
        w = 0.04
        faces = [
            Face([p + base for p in f.polys], f.colour, f.normal) for f in box_faces(-w, w, -hgt, 0.0, -w, w, grey, sun)
        ]
        kind = int(rng.integers(3))
        size = rng.uniform(0.5, 0.9)
        centre = base + np.array([0.0, -hgt - size / 2, -0.06])
        if kind == 0:
            panel = disc(centre, (1, 0, 0), (0, 1, 0), size / 2, 16)
            inner = disc(centre - np.array([0, 0, 0.01]), (1, 0, 0), (0, 1, 0), size / 2 * 0.75, 16)
            cols = ((40, 40, 200), (240, 240, 240))
        elif kind == 1:
            panel = np.array(
                [centre + [0, -size / 2, 0], centre + [size / 2, size / 2.5, 0], centre + [-size / 2, size / 2.5, 0]]
            )
            inner = centre - np.array([0, 0, 0.01]) + (panel - centre) * 0.7
            cols = ((40, 40, 200), (240, 240, 240))
        else:
            panel = np.array(
                [
                    centre + [-size / 2, -size / 2, 0],
                    centre + [size / 2, -size / 2, 0],
                    centre + [size / 2, size / 2, 0],
                    centre + [-size / 2, size / 2, 0],
                ]
            )
            inner = centre - np.array([0, 0, 0.01]) + (panel - centre) * 0.8
            cols = (_jitter(rng, (160, 90, 30), 30), (240, 240, 240))
        faces.append(Face([panel], shade(cols[0], None, sun, ambient=0.8), None))
        faces.append(Face([inner], shade(cols[1], None, sun, ambient=0.8), None))
        groups.append(Group(LAYER_NEAR, faces, base))
        pos += rng.uniform(25, 80)
    pos = s0 + rng.uniform(0, 20)
    if rng.random() < 0.6:
        gap = rng.uniform(8, 20)
        while pos < s1:
            groups.append(_tree(rng, road, pos, curb_x + side * rng.uniform(1.0, 2.0), sun))
            pos += gap * rng.uniform(0.7, 1.3)


def _background(rng, road, groups, s0, s1, sun):
    """A jagged tree line / hills far beside and beyond the road."""
    for side in (-1, 1):
        x = side * rng.uniform(70, 110)
        ss = np.arange(s0, s1 + 30, 15.0)
        tops = rng.uniform(4, 18, size=len(ss))
        lo = road.point(ss, x, 0.0)
        hi = road.point(ss, x, tops)
        polys = [np.array([lo[i], lo[i + 1], hi[i + 1], hi[i]]) for i in range(len(ss) - 1)]
        col = _jitter(rng, (90, 120, 100), 20)
        groups.append(
            Group(
                LAYER_FAR,
                [Face(polys, shade(col, None, sun, ambient=0.6), None)],
                road.point((s0 + s1) / 2, x * 2, 0.0),
            )
        )
    end = s1 + 20
    xs = np.linspace(-150, 150, 30)
    tops = rng.uniform(5, 25, size=len(xs))
    lo = road.point(end, xs, 0.0)
    hi = road.point(end, xs, tops)
    polys = [np.array([lo[i], lo[i + 1], hi[i + 1], hi[i]]) for i in range(len(xs) - 1)]
    col = _jitter(rng, (100, 125, 110), 20)
    groups.append(Group(LAYER_FAR, [Face(polys, shade(col, None, sun, ambient=0.6), None)], road.point(end, 0.0, 1e4)))
