import math

import numpy as np
import pytest

from geomono.rotation import R_cam_level_from_angles, angles_from_R_cam_level
from geomono.synth import write_dataset
from geomono.synth.generate import KITTI_P2, CameraConfig, SynthConfig
from geomono.synth.sequence import Drive, spring_process

SMALL = SynthConfig(camera=CameraConfig(width=621, height=188, P2=KITTI_P2 * [[0.5], [0.5], [1.0]]))


def test_spring_process_has_about_the_requested_std_and_is_smooth():
    rng = np.random.default_rng(0)
    sigma = math.radians(1.0)
    x = spring_process(rng, 4000, 0.1, sigma)
    assert 0.7 * sigma < x.std() < 1.3 * sigma
    # Consecutive frames are correlated (a damped process, not white noise).
    assert np.corrcoef(x[:-1], x[1:])[0, 1] > 0.3
    assert np.all(spring_process(rng, 10, 0.1, 0.0) == 0)


def test_spring_process_std_is_sigma_with_bumps_as_heavy_tails():
    # a docstring audit (session 36): the kicks were sized with w where w^3 belongs, so the bumps carried 0.5 % of
    # sigma^2 (not 30 %) and the std was 0.84 sigma; a Gaussian process has excess kurtosis 0 (it read -0.1..0.0)
    from scipy.stats import kurtosis

    for seed in range(3):
        x = spring_process(np.random.default_rng(seed), 20000, 0.1, 1.0)
        assert 0.95 < x.std() < 1.05 and kurtosis(x) > 0.8


def test_a_drives_pitch_does_not_depend_on_the_frame_rate():
    # The braking dive came from a speed differentiated per frame (white noise of std ~0.8 / sqrt(dt)):
    # over a minute with sigma 1 deg, pitch std 0.91 / 1.35 / 1.70 deg at 2 / 30 / 100 fps, roll 0.81-0.87.
    sigma = math.radians(1.0)
    stats = {}
    for fps in (2.0, 30.0, 100.0):
        pitch_std, roll_std, rate = [], [], []
        for seed in range(4):
            drive = Drive(SynthConfig(sigma_rad=sigma), seed, fps=fps)
            drive._setup(int(60 * fps))
            pitch_std.append(drive.pitch.std())
            roll_std.append(drive.roll.std())
            rate.append(np.abs(np.diff(drive.pitch)).mean() * fps)
            assert np.abs(drive.accel).max() < 3.0  # m/s^2: everyday driving, not a 21 m/s^2 jolt
            assert np.all(drive.speed >= 2.0) and np.allclose(np.diff(drive.speed), drive.accel[:-1] / fps)
        stats[fps] = np.mean(pitch_std), np.mean(roll_std), np.mean(rate)
    for fps, (pitch_std, roll_std, _) in stats.items():
        assert 0.85 < pitch_std / roll_std < 1.2, (fps, pitch_std, roll_std)
    assert stats[100.0][0] < 1.1 * stats[2.0][0]
    assert stats[100.0][2] < 1.5 * stats[30.0][2]  # the pitch rate converges (it grew as sqrt(fps))


def test_flat_straight_drive_poses_agree_with_the_attitude():
    d = Drive(SMALL, 3, curvy=False, hilly=False)
    frames = list(d.frames(8))
    T = [np.array(r).reshape(3, 4) for r in d.pose_rows]
    np.testing.assert_allclose(T[0], np.eye(4)[:3], atol=1e-12)
    R0 = R_cam_level_from_angles(frames[0].pitch_rad, frames[0].roll_rad)
    for i, (f, Ti) in enumerate(zip(frames, T)):
        R = Ti[:, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        # CONVENTIONS.md: R_cam_i_level0 = T_0_i[:3, :3].T @ R_cam0_level0 -> Rz(roll) Rx(pitch) Ry(yaw).
        pitch, roll, _ = angles_from_R_cam_level(R.T @ R0)
        assert abs(pitch - f.pitch_rad) < 1e-9 and abs(roll - f.roll_rad) < 1e-9
        if i:
            step = np.linalg.norm(Ti[:, 3] - T[i - 1][:, 3])
            assert 0.15 < step < 2.0  # 1.5 .. 20 m/s at 10 fps
    # Labels of every frame: label_2 is the level label moved by the frame's attitude.
    n_labels = 0
    for f in frames:
        R = R_cam_level_from_angles(f.pitch_rad, f.roll_rad)
        for o, lv in zip(f.labels_cam, f.labels_level):
            if o.type != "DontCare":
                t = SMALL.camera.t_m
                np.testing.assert_allclose(o.location, R @ (np.array(lv.location) + t) - t, atol=1e-9)
                assert 3.0 <= lv.location[2] <= 70.0 and abs(lv.location[1] - 1.65) < 0.05
                n_labels += 1
    assert n_labels >= 5
    # Attitude is a smooth process: frame-to-frame changes well below independent draws.
    pitches = np.array([f.pitch_rad for f in frames])
    assert np.abs(np.diff(pitches)).max() < math.radians(2.0)


@pytest.mark.parametrize("seed", [11])
def test_sequence_writes_video_poses_times_and_is_deterministic(tmp_path, seed):
    import av

    write_dataset(tmp_path / "a", 6, seed, SMALL, sequence=True)
    write_dataset(tmp_path / "b", 6, seed, SMALL, sequence=True)
    root = tmp_path / "a"
    poses = np.loadtxt(root / "poses.txt")
    times = np.loadtxt(root / "times.txt")
    assert poses.shape == (6, 12) and times.shape == (6,)
    np.testing.assert_allclose(np.diff(times), 0.1, atol=1e-9)
    with av.open(str(root / "video.mp4")) as c:
        n = sum(1 for _ in c.decode(video=0))
    assert n == 6
    for name in ("poses.txt", "times.txt", "attitude.csv", "image_2/000005.png", "label_2/000005.txt"):
        assert (root / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    lines = (root / "attitude.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[-1].startswith("000005,")


def test_hilly_drive_poses_differ_from_the_attitude_by_the_change_of_grade():
    d = Drive(SMALL, 8)
    n = 600
    rows = d.plan(n)
    R0 = R_cam_level_from_angles(float(d.pitch[0]), float(d.roll[0]))
    spread = []
    for i in range(0, n, 25):
        T = np.array(rows[i]).reshape(3, 4)
        pitch, roll, _ = angles_from_R_cam_level(T[:, :3].T @ R0)
        dgrade = d.road_grade_rad(i) - d.road_grade_rad(0)
        # Climbing (grade up) tilts the camera up against frame 0's level frame: pitch falls.
        assert abs(pitch - (d.pitch[i] - dgrade)) < math.radians(0.02)
        assert abs(roll - d.roll[i]) < math.radians(0.1)
        spread.append(dgrade)
    assert np.ptp(spread) > math.radians(0.5)  # the drive does change grade
    # frames() renders the drive plan() describes: the same attitude series and the same first pose.
    d2 = Drive(SMALL, 8)
    it = d2.frames(n)
    next(it)
    np.testing.assert_allclose(d2.pitch, d.pitch)
    np.testing.assert_allclose(np.array(d2.pose_rows[0]), np.array(rows[0]))


def test_traffic_on_a_curve_follows_the_roads_tangent_where_it_stands(monkeypatch):
    # A drive's cars (moving, parked, the one ahead) head along the road at their own arc length: on a road bent
    # into an 80 m circle the road ahead has turned by up to 1.3 rad from the ego car's heading, and every car's
    # heading follows that turn (the tangent worked out from the circle), within its yaw of a few hundredths of a rad
    from helpers_synth import car_heading_errors, circular_road

    import geomono.synth.sequence as sequence

    radius = 80.0
    real = sequence.make_road
    monkeypatch.setattr(sequence, "make_road", lambda *a, **k: circular_road(real(*a, **k), radius))
    d = Drive(SMALL, 4, curvy=False, hilly=False)
    d._setup(30)
    errors, turns = [], []
    for i in (0, 15, 29):
        view = d._view(i)
        e, t = car_heading_errors(d._objects(i, view), view, radius)
        errors.extend(e)
        turns.extend(t)
    assert np.sum(np.array(turns) > 0.3) >= 3, turns  # cars where the road has turned well past the yaw noise
    assert np.max(errors) < 0.15, errors  # the yaw noise: N(0, 0.01) ahead, N(0, 0.02) moving, N(0, 0.03) parked
