"""KITTI odometry files: ``poses/XX.txt``, ``calib.txt``, ``times.txt``; KITTI and TUM trajectory writers.

Poses (``CONVENTIONS.md``): one line per frame, 12 numbers, the row-major 3x4 ``T_0_i`` that maps points
of camera-0 frame ``i`` into camera-0 frame 0 (metres). ``calib.txt`` holds ``P0..P3`` (3x4) and ``Tr``
(velodyne -> cam0, 3x4). ``times.txt`` holds one time in seconds a line.

The trajectory writers produce files that evo (Grupp, https://github.com/MichaelGrupp/evo) reads:

- KITTI format: 12 numbers a line, row-major ``T_0_i[:3, :4]`` (no timestamps; ``evo_ape kitti``).
- TUM format: ``timestamp tx ty tz qx qy qz qw`` a line (Sturm et al., IROS 2012; ``evo_ape tum``).

Every malformed file raises :class:`~geomono.errors.PosesError` naming the file and the line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geomono import video
from geomono.camera import Intrinsics
from geomono.errors import CalibFormatError, CameraError, PosesError, read_text, write_file_atomic
from geomono.kitti import PROJECTION_KEYS, calib_matrix, projection_key, projection_matrix, read_calib

#: Largest ``max |R^T R - I|`` accepted for a pose's rotation. KITTI prints 7 significant digits
#: (errors ~2e-7); 1e-3 still admits files rounded to 4 decimals and rejects anything that is not a rotation.
ORTHONORMAL_TOL = 1e-3
#: Largest translation a pose may have, m (ten thousand km): beyond it the distances overflowed into NaN statistics.
MAX_TRANSLATION_M = 1e7


@dataclass(frozen=True)
class Poses:
    """A KITTI odometry ground-truth trajectory.

    Attributes
    ----------
    T_0_i : (N, 4, 4) float64
        Homogeneous ``T_0_i`` (camera-0 frame ``i`` -> frame 0), metres; rotations projected onto SO(3).
    path : Path or None
        The file it was read from.
    """

    T_0_i: np.ndarray
    path: Path | None = None

    def __len__(self) -> int:
        return int(self.T_0_i.shape[0])

    @property
    def R_0_i(self) -> np.ndarray:
        """(N, 3, 3) float64 rotations, frame ``i`` -> frame 0."""
        return self.T_0_i[:, :3, :3]

    @property
    def positions_m(self) -> np.ndarray:
        """(N, 3) float64 camera centres in frame 0, metres."""
        return self.T_0_i[:, :3, 3]

    def distance_m(self) -> np.ndarray:
        """(N,) float64 distance driven from frame 0 to each frame along the trajectory, metres."""
        steps = np.linalg.norm(np.diff(self.positions_m, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    def name(self) -> str:
        """The file name for messages (``poses/06.txt``) or ``<poses>``."""
        if self.path is None:
            return "<poses>"
        return f"{self.path.parent.name}/{self.path.name}" if self.path.parent.name else self.path.name


def project_to_so3(R: np.ndarray) -> np.ndarray:
    """Nearest rotation to a (3, 3) matrix in the Frobenius norm (SVD, det +1), (3, 3) float64.

    ``R = U diag(1, 1, det(U V^T)) V^T`` for ``M = U S V^T``: the rotation maximising ``trace(R^T M)``
    (Umeyama, PAMI 1991, eq. 40 and 43, as evo's alignment uses it).
    """
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def parse_pose_line(line: str, where: str) -> np.ndarray:
    """One poses line -> (4, 4) float64 ``T_0_i``; ``where`` (``file:line``) prefixes every error."""
    fields = line.replace(",", " ").split()
    if len(fields) != 12:
        raise PosesError(f"{where}: expected 12 numbers (row-major 3x4 T_0_i), got {len(fields)}")
    try:
        values = np.array([float(x) for x in fields], dtype=np.float64)
    except ValueError:
        bad = next(x for x in fields if not _is_float(x))
        raise PosesError(f"{where}: not a number: {bad!r}") from None
    if not np.all(np.isfinite(values)):
        raise PosesError(f"{where}: NaN or infinity in the pose")
    M = values.reshape(3, 4)
    R = M[:, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # entries of 1e300: inf, refused below (a warning on stderr)
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        det = float(np.linalg.det(R))
    if not err <= ORTHONORMAL_TOL or not det > 0:
        raise PosesError(f"{where}: rotation is not orthonormal (max |R^T R - I| = {err:.2g}, det = {det:.4g})")
    if np.abs(M[:, 3]).max() > MAX_TRANSLATION_M:
        raise PosesError(f"{where}: a translation of {np.abs(M[:, 3]).max():g} m is not a vehicle's pose")
    T = np.eye(4)
    T[:3, :3] = project_to_so3(R)
    T[:3, 3] = M[:, 3]
    return T


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_poses(path: str | Path) -> Poses:
    """Read a KITTI odometry ``poses/XX.txt`` file.

    Blank lines are allowed only at the end of the file (a blank line inside would shift every index).

    Returns
    -------
    Poses
        ``T_0_i`` (N, 4, 4) float64, metres.

    Raises
    ------
    PosesError
        Missing file, empty file, a line with a column count other than 12, a non-number, NaN/inf, or a
        rotation that is not orthonormal; the message names ``file:line``.
    """
    path = Path(path)
    lines = read_text(path, "poses file", PosesError).splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise PosesError(f"{path}: poses file is empty")
    T = np.empty((len(lines), 4, 4))
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            raise PosesError(f"{path}:{lineno}: blank line inside the poses file (every line is one frame)")
        T[lineno - 1] = parse_pose_line(line, f"{path}:{lineno}")
    return Poses(T, path)


def check_covers(poses: Poses, frame_indices, source: str = "the images") -> None:
    """Raise :class:`PosesError` when a frame index has no pose line (fewer lines than images).

    Parameters
    ----------
    frame_indices : iterable of int
        0-based pose indices that are needed.
    source : str
        Where the indices come from, for the message.
    """
    indices = [int(i) for i in frame_indices]
    if not indices:
        return
    worst = max(indices)
    if worst >= len(poses) or min(indices) < 0:
        bad = worst if worst >= len(poses) else min(indices)
        raise PosesError(
            f"{poses.path or '<poses>'}: has {len(poses)} lines, but frame {bad:06d} of {source} needs line {bad + 1}"
        )


def read_times(path: str | Path) -> np.ndarray:
    """Read a KITTI ``times.txt``: (N,) float64 seconds, one a line, non-decreasing (:func:`geomono.video.read_times`).

    Raises
    ------
    PosesError
        Missing file, a line with other than one number, NaN/inf, or a time earlier than the one before;
        the message names ``file:line``.
    """
    return video.read_times(path, error=PosesError)


@dataclass(frozen=True)
class OdometryCalib:
    """A KITTI odometry ``calib.txt``.

    Attributes
    ----------
    P : dict of str -> (3, 4) float64
        Projection matrices present (``P0`` .. ``P3``, and KITTI raw's ``P_rect_00`` / ``P_rect_02``), rectified
        camera frames, px.
    T_cam0_velo : (4, 4) float64 or None
        ``Tr`` (velodyne -> camera 0), metres, when the file has it.
    path : Path or None
    """

    P: dict
    T_cam0_velo: np.ndarray | None = None
    path: Path | None = None

    def intrinsics(self, width: int | None = None, height: int | None = None) -> Intrinsics:
        """Intrinsics of camera 2 (``P2``), else camera 0 (``P0``), as ``--calib`` does (``PROJECTION_KEYS``)."""
        key = projection_key(self.P)
        if key is None:
            raise PosesError(f"{self.path}: no P2 or P0 matrix")
        try:
            return Intrinsics.from_P(self.P[key], width, height)
        except CameraError as exc:
            raise PosesError(f"{self.path}: {key}: {exc}") from None


def read_odometry_calib(path: str | Path) -> OdometryCalib:
    """Read a KITTI odometry ``calib.txt`` (``P0: ...`` .. ``P3: ...``, ``Tr: ...``).

    Raises
    ------
    PosesError
        Missing or unparsable file, a matrix without 12 values, no projection matrix at all.
    """
    path = Path(path)
    try:
        raw = read_calib(path)
    except CalibFormatError as exc:
        raise PosesError(str(exc)) from None
    try:
        P = {key: calib_matrix(raw, path, key) for key in ("P0", "P1", "P2", "P3", *PROJECTION_KEYS) if key in raw}
        if not P:
            projection_matrix(raw, path)
        T = None
        if "Tr" in raw:
            T = np.eye(4)
            T[:3, :4] = calib_matrix(raw, path, "Tr")
    except CalibFormatError as exc:
        raise PosesError(str(exc)) from None
    return OdometryCalib(P, T, path)


# ------------------------------------------------------------------------------------------ writers
def quat_xyzw_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(qx, qy, qz, qw)`` of a rotation, ``qw >= 0``, (4,) float64 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    # Shepperd (J. Guidance and Control 1978): pivot on the largest of qw, qx, qy, qz for stability.
    if tr > max(R[0, 0], R[1, 1], R[2, 2]):
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4.0]
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [s / 4.0, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, s / 4.0, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4.0, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def R_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """(3, 3) float64 rotation of a quaternion ``(qx, qy, qz, qw)`` (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _as_T(T_0_i: np.ndarray) -> np.ndarray:
    T = np.asarray(T_0_i, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"T_0_i must be (N, 4, 4) or (N, 3, 4), got {T.shape}")
    if T.shape[0] == 0 or not np.all(np.isfinite(T[:, :3, :4])):  # files the readers refuse (empty, NaN)
        raise ValueError(f"T_0_i must hold at least one pose, all finite, got {T.shape[0]} poses")
    return T


def write_kitti_trajectory(path: str | Path, T_0_i: np.ndarray) -> None:
    """Write poses in the KITTI format: 12 numbers a line, row-major ``T_0_i[:3, :4]``, ``%.9e``.

    Parameters
    ----------
    T_0_i : (N, 4, 4) or (N, 3, 4) float64, frame ``i`` -> frame 0, metres.

    Raises ValueError for a pose :func:`read_poses` would refuse (each line is read back first: a rotation that
    is not one, a translation no vehicle has).
    """
    T = _as_T(T_0_i)
    lines = [" ".join(f"{v:.9e}" for v in T[i, :3, :4].ravel()) for i in range(T.shape[0])]
    for i, line in enumerate(lines):
        try:
            parse_pose_line(line, f"pose {i}")
        except PosesError as exc:
            raise ValueError(f"write_kitti_trajectory: {exc}") from None
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(path, "\n".join(lines) + "\n")


def write_tum_trajectory(path: str | Path, times_s: np.ndarray, T_0_i: np.ndarray) -> None:
    """Write poses in the TUM format: ``timestamp tx ty tz qx qy qz qw`` a line.

    Parameters
    ----------
    times_s : (N,) float64 seconds.
    T_0_i : (N, 4, 4) or (N, 3, 4) float64, frame ``i`` -> frame 0, metres.
    """
    T = _as_T(T_0_i)
    times_s = np.asarray(times_s, dtype=np.float64).ravel()
    if times_s.shape[0] != T.shape[0]:
        raise ValueError(f"{times_s.shape[0]} times for {T.shape[0]} poses")
    if not np.all(np.isfinite(times_s)):
        raise ValueError("the times must be finite (read_tum_trajectory refuses a NaN)")
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for t, Ti in zip(times_s, T):
        q = quat_xyzw_from_R(Ti[:3, :3])
        values = [t, *Ti[:3, 3], *q]
        lines.append(" ".join(f"{v:.9f}" if k == 0 else f"{v:.9e}" for k, v in enumerate(values)))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(path, "\n".join(lines) + "\n")


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory: ``(times_s (N,), T_0_i (N, 4, 4))``; ``#`` lines are comments.

    Raises
    ------
    PosesError
        A line with other than 8 numbers, NaN, or a zero quaternion; the message names ``file:line``.
    """
    path = Path(path)
    times, Ts = [], []
    for lineno, line in enumerate(read_text(path, "TUM trajectory file", PosesError).splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        where = f"{path}:{lineno}"
        fields = line.replace(",", " ").split()
        if len(fields) != 8:
            raise PosesError(f"{where}: expected 8 numbers (timestamp tx ty tz qx qy qz qw), got {len(fields)}")
        try:
            v = np.array([float(x) for x in fields])
        except ValueError:
            raise PosesError(f"{where}: not a number") from None
        if not np.all(np.isfinite(v)) or np.linalg.norm(v[4:]) < 1e-9:
            raise PosesError(f"{where}: NaN, infinity or a zero quaternion")
        T = np.eye(4)
        T[:3, :3] = R_from_quat_xyzw(v[4:])
        T[:3, 3] = v[1:4]
        times.append(v[0])
        Ts.append(T)
    if not Ts:
        raise PosesError(f"{path}: TUM trajectory is empty")
    return np.array(times), np.array(Ts)
