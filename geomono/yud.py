"""The York Urban Database (Denis, Elder & Estrada, ECCV 2008): images, intrinsics, ground-truth attitude.

Layout (as in ``../shared/data/yud``): ``YorkUrbanDB/<name>/<name>.jpg`` (640x480),
``YorkUrbanDB/<name>/<name>GroundTruthVP_CamParams.mat`` (``vp``: 3x3, columns are unit Manhattan
directions in camera coordinates), ``YorkUrbanDB/cameraParameters.mat`` (``focal`` mm, ``pixelSize``
mm, ``pp`` principal point in 1-based MATLAB pixels) and ``train.txt`` (the 51 names of the ECCV
training split).

Ground truth: the direction among the three closest to the image's y axis is the vertical (the
scene's up/down); pitch and roll follow from it exactly as for a road normal (``CONVENTIONS.md``:
``n_cam = R_cam_level @ [0, 1, 0]``, pointing down). The ground-truth directions are not exactly
orthogonal (87-90 degrees apart), so two horizons can be drawn from them: the line through the two
horizontal vanishing points ``K d_h1 x K d_h2`` (:attr:`YudFrame.horizon`, the definition of the YUD
horizon benchmarks whose AUCs the literature reports, e.g. the evaluation code of Kluger et al., GCPR
2017, ``trueHorizon = cross(tVP1, tVP3)``), and the vanishing line of the vertical,
``K^-T d_vertical`` (:attr:`YudFrame.horizon_vertical`). On the 51 training images they differ by a median
2.7 % and up to 9.4 % of the image height (session 28's audit); ``bench/attitude.py`` reports both, and
``geomono compare`` on :func:`geomono.compare.write_yud_root`'s folder scores against the vertical's (its
``attitude.csv`` holds the vertical's pitch and roll): an estimate of exactly the literature's horizon reads an
AUC of 87.2 % there.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geomono.camera import Intrinsics
from geomono.errors import InputError
from geomono.rotation import angles_from_horizon, normalize_line


@dataclass(frozen=True)
class YudFrame:
    """One York Urban DB image with its ground truth.

    Attributes
    ----------
    name : str
        Image name (``P1020177``).
    image_path : Path
    intr : Intrinsics
        Camera intrinsics (0-based principal point), 640x480.
    vps_cam : (3, 3) float64
        Ground-truth unit directions (columns), cam frame (x right, y down, z forward): the file's
        ``vp`` with its y row negated (the files use y up).
    vertical_index : int
        Column of ``vps_cam`` that is the vertical.
    horizon : (3,) float64
        Ground-truth horizon line through the two horizontal vanishing points, px, ``hypot(a, b) = 1``.
    horizon_vertical : (3,) float64
        The vanishing line of the vertical direction, ``K^-T d_vertical``, px.
    pitch_rad, roll_rad : float
        Ground-truth attitude per ``CONVENTIONS.md``, from the vertical direction.
    """

    name: str
    image_path: Path
    intr: Intrinsics
    vps_cam: np.ndarray
    vertical_index: int
    horizon: np.ndarray
    horizon_vertical: np.ndarray
    pitch_rad: float
    roll_rad: float


def _loadmat(path: Path) -> dict:
    from scipy.io import loadmat

    try:
        return loadmat(str(path))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read MATLAB file ({exc})") from None


def _db_folder(root: Path) -> Path:
    root = Path(root)
    return root / "YorkUrbanDB" if (root / "YorkUrbanDB").is_dir() else root


def yud_intrinsics(root: str | Path) -> Intrinsics:
    """Intrinsics from ``cameraParameters.mat``: ``f = focal / pixelSize`` px, principal point minus 1."""
    db = _db_folder(Path(root))
    m = _loadmat(db / "cameraParameters.mat")
    f_px = float(np.ravel(m["focal"])[0]) / float(np.ravel(m["pixelSize"])[0])
    pp = np.ravel(m["pp"]).astype(np.float64) - 1.0  # MATLAB pixels are 1-based
    return Intrinsics(f_px, f_px, float(pp[0]), float(pp[1]), 640, 480)


def split_names(root: str | Path, split: str = "train") -> list[str]:
    """Image names of a split: ``train`` (``train.txt``, else the ECCV index file) or ``test`` or ``all``."""
    root = Path(root)
    db = _db_folder(root)
    all_names = sorted(p.name for p in db.iterdir() if p.is_dir() and (p / f"{p.name}.jpg").is_file())
    if split == "all":
        return all_names
    if split == "train":
        for txt in (root / "train.txt", db / "train.txt"):
            if txt.is_file():
                return [line.strip() for line in txt.read_text().splitlines() if line.strip()]
    index_file = db / "ECCV_TrainingAndTestImageNumbers.mat"
    names_file = db / "Manhattan_Image_DB_Names.mat"
    if index_file.is_file() and names_file.is_file():
        idx = _loadmat(index_file)["trainingSetIndex" if split == "train" else "testSetIndex"].ravel()
        names_raw = _loadmat(names_file)
        key = next(k for k in names_raw if not k.startswith("__"))
        names = [str(np.ravel(x)[0]).strip("/\\") for x in np.ravel(names_raw[key])]
        wanted = [Path(names[i - 1]).name for i in idx]  # 1-based MATLAB indices
        return [n for n in wanted if n in all_names]
    raise InputError(f"{root}: no train.txt or ECCV split files for split {split!r}")


def ground_truth_attitude(vps_cam: np.ndarray, K: np.ndarray) -> tuple[int, np.ndarray, float, float]:
    """Vertical column, horizon and (pitch, roll) radians from ground-truth directions.

    Parameters
    ----------
    vps_cam : (3, 3) float64, columns are directions in the cam frame.
    K : (3, 3) float64.
    """
    vps = np.asarray(vps_cam, dtype=np.float64)
    vps = vps / np.linalg.norm(vps, axis=0, keepdims=True)
    iv = int(np.argmax(np.abs(vps[1])))
    n_cam = vps[:, iv] * (1.0 if vps[1, iv] >= 0 else -1.0)
    horizon = normalize_line(np.linalg.solve(np.asarray(K, dtype=np.float64).T, n_cam))
    horizon = horizon if horizon[1] >= 0 else -horizon
    pitch, roll = angles_from_horizon(horizon, K)
    return iv, horizon, pitch, roll


def load_frame(root: str | Path, name: str, intr: Intrinsics | None = None) -> YudFrame:
    """One frame of the database with its ground truth."""
    db = _db_folder(Path(root))
    intr = intr or yud_intrinsics(root)
    folder = db / name
    mat = folder / f"{name}GroundTruthVP_CamParams.mat"
    if not mat.is_file():
        raise InputError(f"{mat}: ground-truth file not found")
    vps_file = np.asarray(_loadmat(mat)["vp"], dtype=np.float64)
    # The files' camera frame has y pointing up (checked against the image's own line segments: with
    # y as stored, every estimated pitch and roll comes out with the opposite sign); ours points down.
    vps = np.diag([1.0, -1.0, 1.0]) @ vps_file
    iv, horizon_vertical, pitch, roll = ground_truth_attitude(vps, intr.K)
    horizon = horizon_through_horizontal_vps(vps, iv, intr.K)
    if not (math.isfinite(pitch) and math.isfinite(roll) and np.all(np.isfinite(horizon))):
        raise InputError(f"{mat}: ground-truth directions are degenerate")
    return YudFrame(name, folder / f"{name}.jpg", intr, vps, iv, horizon, horizon_vertical, pitch, roll)


def horizon_through_horizontal_vps(vps_cam: np.ndarray, vertical_index: int, K: np.ndarray) -> np.ndarray:
    """The line through the two horizontal vanishing points ``K d_h1 x K d_h2``, px, ``hypot(a, b) = 1``, ``b >= 0``.

    Parameters
    ----------
    vps_cam : (3, 3) float64, columns are directions in the cam frame.
    vertical_index : the column that is the vertical.
    K : (3, 3) float64.
    """
    K = np.asarray(K, dtype=np.float64)
    h = [j for j in range(3) if j != vertical_index]
    line = normalize_line(np.cross(K @ vps_cam[:, h[0]], K @ vps_cam[:, h[1]]))
    return line if line[1] >= 0 else -line


def iter_frames(root: str | Path, split: str = "train") -> Iterator[YudFrame]:
    """The frames of a split, in the split's order."""
    intr = yud_intrinsics(root)
    for name in split_names(root, split):
        yield load_frame(root, name, intr)
