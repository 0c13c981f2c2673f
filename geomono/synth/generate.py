"""Synthetic KITTI frames: place objects on a random road, render them with a perturbed camera, label them.

One frame = a road and its scenery (:mod:`geomono.synth.world`), Cars, Pedestrians and Cyclists
(:mod:`geomono.synth.scene`) at 3-70 m, a camera attitude ``R_cam_level = Rz(roll) @ Rx(pitch)``,
the image rendered directly by that camera (:mod:`geomono.synth.render`) with lighting, texture,
blur, noise and compression, and KITTI labels in both frames (:mod:`geomono.synth.labels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from geomono.camera import Intrinsics
from geomono.conventions import DRAWN_TILT_LIMIT_DEG
from geomono.kitti import camera_offset_m
from geomono.rotation import R_cam_level_from_angles
from geomono.synth import render as rnd
from geomono.synth.labels import label_objects
from geomono.synth.scene import LAYER_GROUND, Face, Group, SceneObject, object_groups, sample_dimensions, sample_style
from geomono.synth.world import Road, build_world, make_road

# KITTI object-benchmark camera 2 (P2 of the training calib files of 2011_09_26): a fact of the data set.
KITTI_P2 = np.array(
    [[721.5377, 0.0, 609.5593, 44.85728], [0.0, 721.5377, 172.854, 0.2163791], [0.0, 0.0, 1.0, 0.002745884]]
)
# Extrinsics of a KITTI calib file (training/calib/000000.txt of the object benchmark), written for
# tools that expect all keys; the synthetic images do not depend on them.
KITTI_TR_VELO_TO_CAM = np.array(
    [
        [6.927964e-03, -9.999722e-01, -2.757829e-03, -2.457729e-02],
        [-1.162982e-03, 2.749836e-03, -9.999955e-01, -6.127237e-02],
        [9.999753e-01, 6.931141e-03, -1.143899e-03, -3.321029e-01],
    ]
)
KITTI_TR_IMU_TO_VELO = np.array(
    [
        [9.999976e-01, 7.553071e-04, -2.035826e-03, -8.086759e-01],
        [-7.854027e-04, 9.998898e-01, -1.482298e-02, 3.195559e-01],
        [2.024406e-03, 1.482454e-02, 9.998881e-01, -7.997231e-01],
    ]
)
STEREO_BASELINE_M = 0.54  # KITTI's stereo baseline (Geiger et al., IJRR 2013)


@dataclass(frozen=True)
class CameraConfig:
    """The synthetic camera: KITTI's camera 2 by default.

    Attributes
    ----------
    P2 : (3, 4) float64 projection matrix of the image's camera (reference frame: rectified camera 0).
    width, height : image size, px.
    cam_height_m : height of the camera above the road, metres.
    """

    P2: np.ndarray = field(default_factory=lambda: KITTI_P2.copy())
    width: int = 1242
    height: int = 375
    cam_height_m: float = 1.65

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64."""
        return self.P2[:, :3]

    @property
    def t_m(self) -> np.ndarray:
        """Camera 2's offset ``K^-1 P2[:, 3]``, (3,) metres."""
        return camera_offset_m(self.P2)

    @property
    def intrinsics(self) -> Intrinsics:
        """Intrinsics with the image size."""
        return Intrinsics.from_P(self.P2, self.width, self.height)

    def calib(self) -> dict[str, np.ndarray]:
        """KITTI calib matrices ``P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo`` of this camera."""
        K = self.K
        t2 = self.t_m
        P0 = np.hstack([K, np.zeros((3, 1))])
        P1 = np.hstack([K, (K @ np.array([-STEREO_BASELINE_M, 0.0, 0.0]))[:, None]])
        P3 = np.hstack([K, (K @ (t2 - np.array([STEREO_BASELINE_M, 0.0, 0.0])))[:, None]])
        return {
            "P0": P0,
            "P1": P1,
            "P2": self.P2,
            "P3": P3,
            "R0_rect": np.eye(3),
            "Tr_velo_to_cam": KITTI_TR_VELO_TO_CAM,
            "Tr_imu_to_velo": KITTI_TR_IMU_TO_VELO,
        }


@dataclass(frozen=True)
class SynthConfig:
    """What ``geomono synth`` generates.

    Attributes
    ----------
    camera : CameraConfig.
    sigma_rad : std of the per-frame pitch and roll, radians.
    mount_pitch_rad, mount_roll_rad : fixed mounting offset added to every frame, radians.
    min_depth_m, max_depth_m : range of object depths (bottom-centre z), metres.
    effects : apply lighting, blur, noise and compression (off: clean renders for tests).
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    sigma_rad: float = math.radians(1.0)
    mount_pitch_rad: float = 0.0
    mount_roll_rad: float = 0.0
    min_depth_m: float = 3.0
    max_depth_m: float = 70.0
    effects: bool = True


@dataclass(frozen=True)
class Frame:
    """One generated frame.

    Attributes
    ----------
    image : (H, W, 3) uint8 BGR.
    ids : (H, W) object-id buffer (0 scenery, k + 1 object k).
    labels_cam, labels_level : KITTI labels in the perturbed camera frame and the level frame.
    pitch_rad, roll_rad : attitude ``R_cam_level = Rz(roll) @ Rx(pitch)`` of the camera.
    objects : the placed objects (level frame), ``info`` per labelled object.
    """

    image: np.ndarray
    ids: np.ndarray
    labels_cam: list
    labels_level: list
    pitch_rad: float
    roll_rad: float
    objects: list
    info: list


# ---------------------------------------------------------------------------------------------- placement
def _heading_ry(view: rnd.View, direction_world: np.ndarray) -> float:
    d = view.R_level_world @ direction_world
    return math.atan2(-d[2], d[0])


def _road_dir(road: Road, s: float, sign: float, yaw_offset: float = 0.0) -> np.ndarray:
    yaw = float(np.interp(s, road.s_m, road.yaw_rad)) + yaw_offset
    return sign * np.array([math.sin(yaw), 0.0, math.cos(yaw)])


def place_objects(
    rng: np.random.Generator, road: Road, s_ego: float, view: rnd.View, cfg: SynthConfig, density: float = 1.0
) -> list[SceneObject]:
    """Cars on lanes and parked, pedestrians on sidewalks or crossing, cyclists near the edge."""
    placed: list[SceneObject] = []
    radii: list[tuple[np.ndarray, float]] = []

    def try_add(cls, s, x, direction_world, dims=None):
        dims = dims or sample_dimensions(rng, cls)
        loc_w = road.point(s, x, 0.0)
        loc = view.world_to_level(loc_w[None])[0]
        if not (cfg.min_depth_m <= loc[2] <= cfg.max_depth_m):
            return False
        r = 0.5 * math.hypot(dims[1], dims[2])
        for c, rr in radii:
            if math.hypot(*(c - loc[[0, 2]])) < r + rr + 0.3:
                return False
        ry = _heading_ry(view, direction_world)
        obj = SceneObject(cls, dims, tuple(float(v) for v in loc), float(ry), sample_style(rng, cls))
        # Every corner in front of the camera by a margin (objects partly behind it are not labelled).
        from geomono.boxes import box_corners

        if box_corners(dims, loc, ry)[:, 2].min() < 1.0:
            return False
        placed.append(obj)
        radii.append((loc[[0, 2]], r))
        return True

    far = cfg.max_depth_m + 5.0
    lane_w = float(road.lanes_x_m[1] - road.lanes_x_m[0]) if len(road.lanes_x_m) > 1 else 3.5
    for x_lane, d in zip(road.lanes_x_m, road.lane_dirs):
        # In the ego lane the car ahead keeps a gap (its rear at least ~4 m from the camera).
        pos = s_ego + (rng.uniform(7.0, 20.0) if abs(x_lane) < 0.5 else rng.uniform(1.0, 14.0))
        while pos < s_ego + far:
            if rng.random() < 0.55 * density:
                x = x_lane + rng.normal(0, 0.25)
                try_add("Car", pos, x, _road_dir(road, pos, d, rng.normal(0, 0.03)))
            pos += rng.uniform(8.0, 28.0)
    for side, has in ((-1, road.parking_left), (1, road.parking_right)):
        if not has:
            continue
        x_park = (road.road_left_m + 1.1) if side < 0 else (road.road_right_m - 1.1)
        pos = s_ego + rng.uniform(-3.0, 6.0)
        while pos < s_ego + far:
            if rng.random() < 0.7 * density:
                sign = 1.0 if rng.random() < 0.8 else -1.0
                try_add("Car", pos, x_park + rng.normal(0, 0.1), _road_dir(road, pos, sign, rng.normal(0, 0.04)))
            pos += rng.uniform(4.6, 9.0)
    for _ in range(int(rng.poisson(3.0 * density))):
        side = -1 if rng.random() < 0.5 else 1
        edge = road.road_left_m if side < 0 else road.road_right_m
        sw = road.sidewalk_m[0 if side < 0 else 1]
        if rng.random() < 0.2:  # crossing the road
            x = rng.uniform(road.road_left_m + 0.5, road.road_right_m - 0.5)
            s = s_ego + rng.uniform(6, 40)
            direction = _road_dir(road, s, 1.0, math.pi / 2 * (1 if rng.random() < 0.5 else -1))
            try_add("Pedestrian", s, x, direction)
        else:
            x = edge + side * rng.uniform(0.4, max(0.5, sw - 0.4))
            s = s_ego + rng.uniform(3, far)
            direction = _road_dir(road, s, 1.0 if rng.random() < 0.5 else -1.0, rng.normal(0, 0.3))
            cls_dims = sample_dimensions(rng, "Pedestrian")
            if try_add("Pedestrian", s, x, direction, cls_dims) and rng.random() < 0.25:
                try_add("Pedestrian", s + rng.uniform(0.8, 1.5), x + rng.normal(0, 0.4), direction)
    for _ in range(int(rng.poisson(0.8 * density))):
        x = road.lanes_x_m[-1] + lane_w / 2 - rng.uniform(0.5, 1.0)
        s = s_ego + rng.uniform(4, far)
        d = 1.0 if rng.random() < 0.85 else -1.0
        try_add("Cyclist", s, x, _road_dir(road, s, d, rng.normal(0, 0.05)))
    return placed


def shadow_group(obj: SceneObject, sun_level: np.ndarray, cam_height_m: float) -> Group:
    """A dark footprint under an object, offset away from the sun, on the road (ground layer)."""
    from geomono.boxes import box_corners

    h, w, l = obj.dimensions
    grow = 1.15
    c = box_corners((h, w * grow, l * (1.05 if obj.type == "Car" else 1.6)), obj.location, obj.rotation_y)[:4]
    # Offset away from the sun on the ground, a little.
    off = -sun_level * np.array([1.0, 0.0, 1.0]) * 0.3 * h
    poly = c + off
    poly[:, 1] = obj.location[1] - 0.002
    return Group(LAYER_GROUND, [Face([poly], (25.0, 25.0, 28.0), None)], np.asarray(obj.location))


# ---------------------------------------------------------------------------------------------- effects
def _wrap_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of a tile with wrap-around (tileable), float32."""
    pad = int(3 * sigma) + 1
    big = np.pad(img, pad, mode="wrap")
    return cv2.GaussianBlur(big, (0, 0), sigma)[pad:-pad, pad:-pad]


def ground_texture(rng: np.random.Generator, size: int = 128) -> np.ndarray:
    """A tileable asphalt-like grain (size, size) uint8 around 128."""
    fine = _wrap_blur(rng.normal(0.0, 1.0, (size, size)).astype(np.float32), 0.7) * 25
    coarse = _wrap_blur(rng.normal(0.0, 1.0, (size, size)).astype(np.float32), 6.0) * 150
    return np.clip(128 + fine + coarse, 60, 200).astype(np.uint8)


def apply_ground_texture(
    img: np.ndarray,
    tex: np.ndarray,
    view: rnd.View,
    cam_height_m: float,
    metres_per_px: float,
    offset_m=(0.0, 0.0),
    rotation: np.ndarray | None = None,
) -> None:
    """Modulate the pixels below the horizon by a texture lying on the road plane (in place).

    Texture pixel ``(a, b)`` lies at ground coordinates ``(res a - ox, res b - oz)``; with
    ``rotation`` (``R_level_world``) these are world x, z and the texture stays fixed in the world.
    """
    ox, oz = offset_m
    B = (
        np.eye(2)
        if rotation is None
        else np.array([[rotation[0, 0], rotation[0, 2]], [rotation[2, 0], rotation[2, 2]]])
    )
    r = metres_per_px
    t = view.t_m
    # Level point X = (B (r a - ox, r b - oz), h) and image ~ K R (X + t).
    M = np.array(
        [
            [B[0, 0] * r, B[0, 1] * r, -(B[0, 0] * ox + B[0, 1] * oz) + t[0]],
            [0.0, 0.0, cam_height_m + t[1]],
            [B[1, 0] * r, B[1, 1] * r, -(B[1, 0] * ox + B[1, 1] * oz) + t[2]],
        ]
    )
    H = view.K @ view.R_cam_level @ M
    W, Hh = view.width, view.height
    # Rows that can hold road pixels: below the highest point of the horizon inside the image.
    n_cam = view.R_cam_level @ np.array([0.0, 1.0, 0.0])
    line = np.linalg.solve(view.K.T, n_cam)
    if abs(line[1]) < 1e-12:
        return
    v_ends = [-(line[0] * u + line[2]) / line[1] for u in (0.0, W - 1.0)]
    v0 = int(np.clip(math.floor(min(v_ends)), 0, Hh))
    v1 = int(np.clip(math.ceil(max(v_ends)) + 1, 0, Hh))
    if v0 >= Hh:
        return
    shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -v0], [0.0, 0.0, 1.0]])
    # Texture pixels -> image pixels of rows v0..H; warpPerspective wants that map (not its inverse).
    warped = cv2.warpPerspective(
        tex,
        shift @ np.linalg.inv(H),
        (W, Hh - v0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_WRAP,
    )
    if v1 > v0:
        # Only where the ray meets the road in front of the camera (below the horizon).
        u = np.arange(W, dtype=np.float32)
        v = np.arange(v0, v1, dtype=np.float32)
        below = (line[0] * u[None, :] + line[1] * v[:, None] + line[2]) * np.sign(line[1]) > 0
        band = warped[: v1 - v0]
        band[~below] = 128
    sub = img[v0:]
    cv2.multiply(sub, cv2.cvtColor(warped, cv2.COLOR_GRAY2BGR), dst=sub, scale=1.0 / 128.0)


_NOISE_CACHE: dict = {}


def _noise_tiles(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Positive and negative parts of a fixed Gaussian noise tile (512, 2048, 3) uint8 of std ``level``.

    Drawn once per process from a constant seed; frames take a random window of it, so images
    stay a deterministic function of the frame's seed.
    """
    if level not in _NOISE_CACHE:
        if "base" not in _NOISE_CACHE:
            _NOISE_CACHE["base"] = np.random.default_rng(12345).standard_normal((512, 2048), dtype=np.float32)
        g = np.round(_NOISE_CACHE["base"] * level).astype(np.int16)
        pos = np.clip(g, 0, 255).astype(np.uint8)
        neg = np.clip(-g, 0, 255).astype(np.uint8)
        _NOISE_CACHE[level] = (cv2.merge([pos] * 3), cv2.merge([neg] * 3))
    return _NOISE_CACHE[level]


def _vignette(H: int, W: int, strength_pct: int) -> np.ndarray:
    """A radial fall-off multiplier (H, W, 3) uint8 (255 at the centre), cached by size and strength."""
    key = ("vig", H, W, strength_pct)
    if key not in _NOISE_CACHE:
        yy = (np.arange(H, dtype=np.float32) - H / 2) / (H / 2)
        xx = (np.arange(W, dtype=np.float32) - W / 2) / (W / 2)
        m = 1.0 - strength_pct / 100.0 * (xx[None, :] ** 2 * 0.6 + yy[:, None] ** 2 * 0.4)
        _NOISE_CACHE[key] = cv2.merge([np.round(m * 255).astype(np.uint8)] * 3)
    return _NOISE_CACHE[key]


def post_effects(img: np.ndarray, rng: np.random.Generator, jpeg: bool = True) -> np.ndarray:
    """Exposure, colour cast, gamma, vignetting, blur, sensor noise and JPEG compression, (H, W, 3) uint8."""
    H, W = img.shape[:2]
    gain = rng.uniform(0.7, 1.25)
    cast = 1.0 + rng.normal(0.0, 0.03, 3)
    gamma = rng.uniform(0.85, 1.2)
    # Exposure, colour cast and gamma as one lookup table per channel.
    x = np.arange(256, dtype=np.float64) / 255.0
    lut = np.stack([np.clip(255.0 * np.clip(x * gain * c, 0, 1) ** gamma, 0, 255) for c in cast], axis=1)
    out = cv2.LUT(img, np.round(lut).astype(np.uint8).reshape(256, 1, 3))
    strength = int(rng.integers(0, 6)) * 5
    if strength:
        cv2.multiply(out, _vignette(H, W, strength), dst=out, scale=1.0 / 255.0)
    sigma_blur = rng.uniform(0.0, 1.1)
    if sigma_blur > 0.3:
        out = cv2.GaussianBlur(out, (0, 0), sigma_blur)
    # Sensor noise: a random window of a fixed Gaussian tile, added with saturation.
    pos, neg = _noise_tiles(int(rng.integers(1, 6)))
    if H <= pos.shape[0] and W <= pos.shape[1]:
        y0 = int(rng.integers(0, pos.shape[0] - H + 1))
        x0 = int(rng.integers(0, pos.shape[1] - W + 1))
        cv2.add(out, pos[y0 : y0 + H, x0 : x0 + W], dst=out)
        cv2.subtract(out, neg[y0 : y0 + H, x0 : x0 + W], dst=out)
    else:
        noise = np.round(rng.standard_normal((H, W, 1), dtype=np.float32) * 3).astype(np.int16)
        out = np.clip(out.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    if jpeg and rng.random() < 0.8:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(55, 96))])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


# ---------------------------------------------------------------------------------------------- frames
def sample_attitude(rng: np.random.Generator, cfg: SynthConfig) -> tuple[float, float]:
    """``(pitch, roll)`` radians: N(0, sigma) each, plus the mounting offset, within ``DRAWN_TILT_LIMIT_DEG``."""
    pitch = cfg.mount_pitch_rad + float(rng.normal(0.0, cfg.sigma_rad)) if cfg.sigma_rad > 0 else cfg.mount_pitch_rad
    roll = cfg.mount_roll_rad + float(rng.normal(0.0, cfg.sigma_rad)) if cfg.sigma_rad > 0 else cfg.mount_roll_rad
    limit = math.radians(DRAWN_TILT_LIMIT_DEG)
    return min(max(pitch, -limit), limit), min(max(roll, -limit), limit)


def random_look(rng: np.random.Generator) -> dict:
    """Lighting of a scene: sun direction and sky colours."""
    elev = math.radians(rng.uniform(12, 70))
    az = rng.uniform(-math.pi, math.pi)
    sun = np.array([math.cos(elev) * math.sin(az), -math.sin(elev), math.cos(elev) * math.cos(az)])
    overcast = rng.random() < 0.35
    if overcast:
        g = rng.uniform(170, 225)
        top = (g + 5, g, g - 5)
        hor = (min(255, g + 20),) * 3
    else:
        top = (rng.uniform(170, 230), rng.uniform(110, 160), rng.uniform(50, 100))
        hor = (rng.uniform(200, 250), rng.uniform(190, 235), rng.uniform(170, 225))
    return {"sun": -sun if sun[1] > 0 else sun, "sky_top": top, "sky_horizon": hor}


def render_frame(
    rng: np.random.Generator,
    cfg: SynthConfig,
    world: rnd.Compiled,
    objects: list[SceneObject],
    view: rnd.View,
    look: dict,
    tex: np.ndarray,
    tex_offset_m=(0.0, 0.0),
    extra_groups: list | None = None,
    tex_rotation: np.ndarray | None = None,
) -> Frame:
    """Render scenery and objects with ``view`` and label the objects."""
    sun_level = view.R_level_world @ look["sun"]
    obj_groups = [object_groups(o, k + 1, sun_level) for k, o in enumerate(objects)]
    shadows = [shadow_group(o, sun_level, cfg.camera.cam_height_m) for o in objects]
    groups = list(extra_groups or []) + shadows + obj_groups
    bg = rnd.sky(view, rng, look["sky_top"], look["sky_horizon"])

    def texture(img):
        apply_ground_texture(img, tex, view, cfg.camera.cam_height_m, 0.04, tex_offset_m, tex_rotation)

    img, ids = rnd.render(groups, view, bg, len(objects), after_ground=texture if cfg.effects else None, world=world)
    labels_cam, labels_level, info = label_objects(
        objects, obj_groups, view, ids, cfg.camera.t_m, (cfg.min_depth_m, cfg.max_depth_m)
    )
    if cfg.effects:
        img = post_effects(img, rng)
    from geomono.rotation import angles_from_R_cam_level

    pitch, roll, _ = angles_from_R_cam_level(view.R_cam_level)
    return Frame(img, ids, labels_cam, labels_level, pitch, roll, objects, info)


def synth_frame(cfg: SynthConfig, seed: int, index: int) -> Frame:
    """One independent frame: its own road, scenery, objects and attitude, from ``(seed, index)``."""
    rng = np.random.default_rng([int(seed), int(index)])
    cam = cfg.camera
    road = make_road(rng, 230.0, curvy=rng.random() < 0.3, hilly=False)
    s_ego = 20.0
    x_ego = 0.0
    look = random_look(rng)
    world = rnd.Compiled(build_world(rng, road, look["sun"], (s_ego - 10.0, s_ego + 160.0)))
    pitch, roll = sample_attitude(rng, cfg)
    R_world_road = road.frame(s_ego)
    origin = road.point(s_ego, x_ego, cam.cam_height_m)
    view = rnd.View(cam.K, cam.t_m, R_cam_level_from_angles(pitch, roll), cam.width, cam.height, R_world_road.T, origin)
    objects = place_objects(rng, road, s_ego, view, cfg, density=float(rng.uniform(0.5, 1.5)))
    tex = ground_texture(rng)
    return render_frame(rng, cfg, world, objects, view, look, tex, (x_ego, s_ego))
