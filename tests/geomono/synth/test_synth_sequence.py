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
