"""A continuous synthetic drive: ego motion, traffic, suspension pitch and roll, KITTI odometry poses.

The ego car drives along one :class:`~geomono.synth.world.Road` with gentle curves and changes of
grade, at a slowly varying speed, wandering a little in its lane. The ``level`` frame of frame
``i`` is the road's tangent frame under the car (road normal as y). The camera's attitude to it,
``R_cam_level = Rz(roll) @ Rx(pitch)``, is the mounting offset plus the body's pitch and roll: each a
damped spring (natural frequency ``SPRING_HZ``, damping ``DAMPING``) driven by white noise and by
bumps, scaled so that the stationary standard deviation is about ``sigma``; braking and
accelerating pitch the body too.

``poses.txt`` (KITTI odometry format): row ``i`` is ``T_0_i`` (3x4, row-major), mapping points in the
reference camera frame of frame ``i`` (rectified camera 0, the frame of ``label_2``) to that of frame
0. It contains the road's curves and grade and the camera's attitude; the pitch and roll of frame
``i`` relative to frame 0's level frame follow ``CONVENTIONS.md``: on a straight road the pitch from the poses
is the ``attitude.csv`` pitch minus the change of road grade since frame 0 (climbing tilts the camera up);
where the road also turns, the heading change mixes grade into roll and pitch (a QA pass measured +0.35 deg of
pitch difference for a -0.42 deg grade change on a curving 400-frame drive).
``times.txt``: ``i / fps`` seconds. Traffic: cars in the other lanes at per-lane speeds (oncoming in
the opposite lanes), a car ahead in the ego lane keeping a varying gap, parked cars, walking
pedestrians and cyclists; every object is an upright box standing on the road under it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geomono.conventions import DRAWN_TILT_LIMIT_DEG
from geomono.rotation import R_cam_level_from_angles
from geomono.synth import render as rnd
from geomono.synth.generate import (
    Frame,
    SynthConfig,
    ground_texture,
    random_look,
    render_frame,
)
from geomono.synth.scene import LAYER_FAR, Face, Group, SceneObject, sample_dimensions, sample_style, shade
from geomono.synth.world import build_world, make_road, world_style

SPRING_HZ = 1.3  # body pitch/roll natural frequency of a passenger car, ~1-1.5 Hz
DAMPING = 0.35
CHUNK_M = 60.0
AHEAD_M = 190.0


@dataclass
class Mover:
    """A traffic participant in road coordinates: arc length, lateral offset, speed along +s (m/s)."""

    cls: str
    s_m: float
    x_m: float
    speed_mps: float
    heading_sign: float
    yaw_offset_rad: float
    dims: tuple
    style: dict
    follow: bool = False  # in the ego lane: keeps the gap ``s_m`` to the ego car (slowly varying)


def spring_process(rng: np.random.Generator, n: int, dt: float, sigma: float, substeps: int = 10) -> np.ndarray:
    """Damped-spring angle series (n,) radians with white-noise drive and occasional bumps.

    ``x'' + 2 zeta w x' + w^2 x = q xi(t)`` has stationary variance ``q^2 / (4 zeta w^3)``; the white
    noise carries 70 % of ``sigma^2``, bumps (velocity kicks at 0.25 per second) the rest.
    """
    if sigma <= 0:
        return np.zeros(n)
    w = 2 * math.pi * SPRING_HZ
    z = DAMPING
    q = math.sqrt(0.7) * sigma * math.sqrt(4 * z * w**3)
    rate = 0.25
    # Kicks dv at `rate` drive the spring as white noise of intensity rate * E[dv^2] does: variance
    # rate * E[dv^2] / (4 z w^3). (The w^3 was once w, which left the bumps 0.5 % of sigma^2, not 30 %, and the
    # stationary std 0.84 sigma.) E[u^2] = 13/12 for the kick's uniform(0.5, 1.5) size factor u.
    kick = math.sqrt(0.3 * sigma**2 * 4 * z * w**3 / (rate * 13.0 / 12.0))
    h = dt / substeps
    x = rng.normal(0, sigma)
    v = rng.normal(0, sigma * w)
    out = np.empty(n)
    for i in range(n):
        for _ in range(substeps):
            a = -2 * z * w * v - w * w * x
            v += a * h + q * math.sqrt(h) * rng.standard_normal()
            if rng.random() < rate * h:
                v += kick * rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 1.5)
            x += v * h
        out[i] = x
    return out


#: The driver's acceleration: pull towards the cruising speed (1/s), and a smooth Ornstein-Uhlenbeck
#: part, its std (m/s^2) and correlation time (s). Gentle everyday driving: |a| rarely above 1.5 m/s^2.
CRUISE_MPS, CRUISE_PULL, ACCEL_STD, ACCEL_TAU_S = 10.0, 0.3, 0.5, 3.0


def drive_speed(rng: np.random.Generator, n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Speed (n,) m/s and acceleration (n,) m/s^2 of the ego car at frames ``dt`` seconds apart.

    The acceleration is a smooth random process (an Ornstein-Uhlenbeck part, stepped exactly, plus a
    pull towards the cruising speed), and the speed its integral: their statistics do not depend on
    the frame rate, so neither does the braking dive they give the body's pitch. (The speed was once a
    random walk differentiated per frame, whose acceleration was white noise of std ~0.8 / sqrt(dt).)
    One uniform and ``n`` normal draws from ``rng``.
    """
    speed, accel = np.empty(n), np.empty(n)
    v = rng.uniform(6.0, 14.0)
    decay = math.exp(-dt / ACCEL_TAU_S)
    u = a = 0.0
    for i in range(n):
        xi = rng.standard_normal()
        u = ACCEL_STD * xi if i == 0 else u * decay + ACCEL_STD * math.sqrt(1.0 - decay * decay) * xi
        if i:
            v = max(v + a * dt, 2.0)
        a = CRUISE_PULL * (CRUISE_MPS - v) + u
        if v <= 2.0:
            a = max(a, 0.0)
        speed[i], accel[i] = v, a
    return speed, accel


class Drive:
    """One drive of ``frames`` frames; :meth:`frames` yields :class:`Frame` in order.

    Attributes (after construction)
    ----------
    times_s : (n,) float64 frame times.
    pose_rows : (n, 12) float64 KITTI odometry rows ``T_0_i`` (filled as frames are made).
    """

    def __init__(self, cfg: SynthConfig, seed: int, fps: float = 10.0, curvy: bool = True, hilly: bool = True) -> None:
        self.cfg = cfg
        self.curvy, self.hilly = curvy, hilly
        self.seed = int(seed)
        self.fps = float(fps)
        self.rng = np.random.default_rng([self.seed, 1_000_003])
        self.times_s = np.zeros(0)
        self.pose_rows: list = []

    # ------------------------------------------------------------------ set-up
    def _setup(self, n: int) -> None:
        rng = self.rng
        cfg = self.cfg
        dt = 1.0 / self.fps
        self.times_s = np.arange(n) * dt
        self.speed, self.accel = drive_speed(rng, n, dt)
        self.s_ego = 30.0 + np.concatenate([[0.0], np.cumsum(self.speed[:-1] * dt)])
        length = float(self.s_ego[-1]) + AHEAD_M + 2 * CHUNK_M + 40.0
        self.road = make_road(rng, length, curvy=self.curvy, hilly=self.hilly)
        wander_f = rng.uniform(0.05, 0.15)
        self.x_ego = 0.25 * np.sin(2 * math.pi * wander_f * self.times_s + rng.uniform(0, 6))
        self.dxds = np.gradient(self.x_ego, self.s_ego) if n > 1 else np.zeros(n)
        pitch = spring_process(rng, n, dt, cfg.sigma_rad)
        roll = spring_process(rng, n, dt, cfg.sigma_rad)
        # Braking dives the nose (camera pitches down, pitch > 0): ~0.35 deg per m/s^2.
        pitch = pitch - math.radians(0.35) * np.clip(self.accel, -6, 6) * (cfg.sigma_rad > 0)
        limit = math.radians(DRAWN_TILT_LIMIT_DEG)  # (attitude.csv refuses 90 deg)
        self.pitch = np.clip(pitch + cfg.mount_pitch_rad, -limit, limit)
        self.roll = np.clip(roll + cfg.mount_roll_rad, -limit, limit)
        self.look = random_look(rng)
        self.style = world_style(rng)
        self.tex = ground_texture(rng)
        self._chunks: dict[int, list] = {}
        self._compiled_key = None
        self._compiled = None
        self._movers = self._spawn_traffic(rng)
        self._backdrop_tops = rng.uniform(5.0, 35.0, size=72)
        self._T_world_cam0_first = None

    def _spawn_traffic(self, rng: np.random.Generator) -> list[Mover]:
        road = self.road
        movers: list[Mover] = []
        end = road.length_m
        lane_speeds = {}
        for x_lane, d in zip(road.lanes_x_m, road.lane_dirs):
            lane_speeds[float(x_lane)] = d * rng.uniform(5.0, 15.0)
            if abs(x_lane) < 0.5:
                # The ego lane: a car ahead that follows the traffic flow, keeping a varying gap.
                if rng.random() < 0.7:
                    movers.append(
                        Mover(
                            "Car",
                            float(rng.uniform(10.0, 45.0)),
                            float(x_lane),
                            0.0,
                            1.0,
                            float(rng.normal(0, 0.01)),
                            sample_dimensions(rng, "Car"),
                            sample_style(rng, "Car"),
                            follow=True,
                        )
                    )
                continue
            pos = rng.uniform(5.0, 20.0)
            while pos < end:
                if rng.random() < 0.45 and abs(x_lane) + abs(pos - self.s_ego[0]) > 8.0:
                    dims = sample_dimensions(rng, "Car")
                    movers.append(
                        Mover(
                            "Car",
                            pos,
                            float(x_lane + rng.normal(0, 0.2)),
                            lane_speeds[float(x_lane)],
                            float(d),
                            float(rng.normal(0, 0.02)),
                            dims,
                            sample_style(rng, "Car"),
                        )
                    )
                pos += rng.uniform(12.0, 40.0)
        for side, has in ((-1, road.parking_left), (1, road.parking_right)):
            if not has:
                continue
            x_park = (road.road_left_m + 1.1) if side < 0 else (road.road_right_m - 1.1)
            pos = rng.uniform(0.0, 6.0)
            while pos < end:
                if rng.random() < 0.6:
                    dims = sample_dimensions(rng, "Car")
                    movers.append(
                        Mover(
                            "Car",
                            pos,
                            float(x_park + rng.normal(0, 0.1)),
                            0.0,
                            1.0 if rng.random() < 0.8 else -1.0,
                            float(rng.normal(0, 0.03)),
                            dims,
                            sample_style(rng, "Car"),
                        )
                    )
                pos += rng.uniform(4.8, 9.0)
        for _ in range(int(end / 25.0)):
            side = -1 if rng.random() < 0.5 else 1
            edge = road.road_left_m if side < 0 else road.road_right_m
            sw = road.sidewalk_m[0 if side < 0 else 1]
            sign = 1.0 if rng.random() < 0.5 else -1.0
            movers.append(
                Mover(
                    "Pedestrian",
                    rng.uniform(0, end),
                    float(edge + side * rng.uniform(0.4, max(0.5, sw - 0.4))),
                    sign * rng.uniform(0.8, 1.6),
                    sign,
                    float(rng.normal(0, 0.1)),
                    sample_dimensions(rng, "Pedestrian"),
                    sample_style(rng, "Pedestrian"),
                )
            )
        x_bike = float(
            road.lanes_x_m[-1] + (road.lanes_x_m[1] - road.lanes_x_m[0] if len(road.lanes_x_m) > 1 else 3.5) / 2 - 0.8
        )
        for _ in range(int(end / 120.0)):
            movers.append(
                Mover(
                    "Cyclist",
                    rng.uniform(0, end),
                    x_bike,
                    rng.uniform(3.0, 6.0),
                    1.0,
                    float(rng.normal(0, 0.03)),
                    sample_dimensions(rng, "Cyclist"),
                    sample_style(rng, "Cyclist"),
                )
            )
        return movers

    # ------------------------------------------------------------------ per frame
    def _world(self, s_ego: float) -> rnd.Compiled:
        """Scenery chunks covering ``[s_ego - CHUNK_M, s_ego + AHEAD_M]``, each built once from its own seed."""
        k0 = max(0, int((s_ego - 20.0) // CHUNK_M))
        k1 = int((s_ego + AHEAD_M) // CHUNK_M)
        key = (k0, k1)
        if key == self._compiled_key:
            return self._compiled
        groups = []
        for k in range(k0, k1 + 1):
            if k not in self._chunks:
                rng = np.random.default_rng([self.seed, 2_000_003, k])
                self._chunks[k] = build_world(
                    rng, self.road, self.look["sun"], (k * CHUNK_M, (k + 1) * CHUNK_M), style=self.style, backdrop=False
                )
            groups += self._chunks[k]
        for k in [k for k in self._chunks if k < k0]:
            del self._chunks[k]
        self._compiled_key = key
        self._compiled = rnd.Compiled(groups)
        return self._compiled

    def _backdrop(self, view: rnd.View, yaw_world: float) -> Group:
        """Far hills on a 450 m ring around the camera, fixed in world azimuth; level frame."""
        n = len(self._backdrop_tops)
        radius = 450.0
        h = self.cfg.camera.cam_height_m
        polys = []
        for j in range(n):
            a0, a1 = 2 * math.pi * j / n, 2 * math.pi * (j + 1) / n
            # Azimuth relative to the level frame's forward axis.
            r0, r1 = a0 - yaw_world, a1 - yaw_world
            if math.cos((r0 + r1) / 2) < 0.2:
                continue
            t0, t1 = self._backdrop_tops[j], self._backdrop_tops[(j + 1) % n]
            p0 = np.array([radius * math.sin(r0), h, radius * math.cos(r0)])
            p1 = np.array([radius * math.sin(r1), h, radius * math.cos(r1)])
            polys.append(np.array([p0, p1, p1 - [0, t1, 0], p0 - [0, t0, 0]]))
        # Far ground between the end of the scenery and the hills.
        ground = []
        for j in range(-6, 6):
            a0, a1 = j * 0.2, (j + 1) * 0.2
            ground.append(
                np.array(
                    [
                        [150 * math.sin(a0), h, 150 * math.cos(a0)],
                        [150 * math.sin(a1), h, 150 * math.cos(a1)],
                        [radius * math.sin(a1), h, radius * math.cos(a1)],
                        [radius * math.sin(a0), h, radius * math.cos(a0)],
                    ]
                )
            )
        sun_level = view.R_level_world @ self.look["sun"]
        return Group(
            LAYER_FAR,
            [
                Face(ground, shade(self.style["verge"], np.array([0, -1.0, 0]), sun_level), None),
                Face(polys, shade((95, 120, 105), None, sun_level, ambient=0.6), None),
            ],
            np.array([0.0, 0.0, 1e5]),
        )

    def _view(self, i: int) -> rnd.View:
        cam = self.cfg.camera
        road = self.road
        s = float(self.s_ego[i])
        R_world_level = road.frame(s)
        # Ego heading: the road tangent plus the yaw of the lane wander.
        dxds = float(self.dxds[i])
        yaw = math.atan(dxds)
        c, sy = math.cos(yaw), math.sin(yaw)
        R_world_level = R_world_level @ np.array([[c, 0, sy], [0, 1, 0], [-sy, 0, c]])
        ground_pt = road.point(s, float(self.x_ego[i]), 0.0)
        origin = ground_pt - cam.cam_height_m * R_world_level[:, 1]
        R_cam_level = R_cam_level_from_angles(float(self.pitch[i]), float(self.roll[i]))
        return rnd.View(cam.K, cam.t_m, R_cam_level, cam.width, cam.height, R_world_level.T, origin)

    def _objects(self, i: int, view: rnd.View) -> list[SceneObject]:
        road = self.road
        t = float(self.times_s[i])
        out = []
        from geomono.boxes import box_corners

        for m in self._movers:
            if m.follow:
                s = float(self.s_ego[i]) + m.s_m + 0.25 * m.s_m * math.sin(0.15 * t + m.s_m)
            else:
                s = m.s_m + m.speed_mps * t
            if not (0.0 <= s <= road.length_m):
                continue
            if abs(s - self.s_ego[i]) > self.cfg.max_depth_m + 40.0:
                continue
            loc = view.world_to_level(road.point(s, m.x_m, 0.0)[None])[0]
            yaw = float(np.interp(s, road.s_m, road.yaw_rad)) + m.yaw_offset_rad
            if m.cls == "Pedestrian" and m.speed_mps == 0:
                yaw += math.pi / 2
            d_world = m.heading_sign * np.array([math.sin(yaw), 0.0, math.cos(yaw)])
            d = view.R_level_world @ d_world
            ry = math.atan2(-d[2], d[0])
            # The box stands on the local road surface, upright in the level frame.
            loc[1] = float(loc[1])
            if box_corners(m.dims, loc, ry)[:, 2].max() < 0.5:  # wholly behind the camera
                continue
            if loc[2] > self.cfg.max_depth_m + 30.0:
                continue
            # Moving cars must not overlap the ego car itself.
            if abs(loc[0]) < 1.8 and -6.0 < loc[2] < 3.0:
                continue
            out.append(SceneObject(m.cls, m.dims, tuple(float(v) for v in loc), float(ry), m.style))
        return out

    def _pose_row(self, view: rnd.View) -> np.ndarray:
        """``T_0_i`` of the reference camera (camera 0) as 12 numbers."""
        R = view.R_cam_level
        t = view.t_m
        R_world_level = view.R_level_world.T
        # Camera 0 of the perturbed rig: X_cam0 = R (X_level + t) - t, so its centre is R^T t - t in level.
        R_world_cam0 = R_world_level @ R.T
        c_world = view.origin_world + R_world_level @ (R.T @ t - t)
        T = np.eye(4)
        T[:3, :3] = R_world_cam0
        T[:3, 3] = c_world
        if self._T_world_cam0_first is None:
            self._T_world_cam0_first = T
        T0i = np.linalg.inv(self._T_world_cam0_first) @ T
        return T0i[:3, :].ravel()

    def plan(self, n: int) -> list[np.ndarray]:
        """Lay out a drive of ``n`` frames without rendering it; returns the ``T_0_i`` rows (n, 12).

        The same layout :meth:`frames` renders (same seed, same road, attitude and poses).
        """
        self._setup(n)
        self._T_world_cam0_first = None
        return [self._pose_row(self._view(i)) for i in range(n)]

    def road_grade_rad(self, i: int) -> float:
        """Road grade under the ego car at frame ``i`` (after :meth:`plan` or :meth:`frames`), radians."""
        return float(np.interp(self.s_ego[i], self.road.s_m, self.road.grade_rad))

    def frames(self, n: int):
        """Yield ``n`` consecutive frames (and fill :attr:`pose_rows`)."""
        self._setup(n)
        self.pose_rows = []
        for i in range(n):
            view = self._view(i)
            world = self._world(float(self.s_ego[i]))
            objects = self._objects(i, view)
            rng = np.random.default_rng([self.seed, 3_000_017, i])
            R_lw = view.R_level_world
            yaw_world = math.atan2(R_lw[0, 2], R_lw[0, 0])
            extra = [self._backdrop(view, -yaw_world)]
            o = view.origin_world
            offset = (float(o[0]) % 5.12, float(o[2]) % 5.12)
            frame = render_frame(
                rng,
                self.cfg,
                world,
                objects,
                view,
                self.look,
                self.tex,
                tex_offset_m=offset,
                extra_groups=extra,
                tex_rotation=R_lw,
            )
            self.pose_rows.append(self._pose_row(view))
            yield frame


__all__ = ["Drive", "spring_process", "Frame"]
