"""Shared test fixtures: the real data of ``../shared/data`` (or ``$GEOMONO_DATA``).

A user's clone has no such folder: tests that need it skip with a reason. ``GEOMONO_REQUIRE_DATA=1``
(set by ``.ci/run``) turns every such skip into a failure.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path | None:
    """The shared data folder, or None when it is not there."""
    env = os.environ.get("GEOMONO_DATA")
    root = Path(env) if env else REPO_ROOT.parent / "shared" / "data"
    return root if root.is_dir() else None


def require_data(*parts: str) -> Path:
    """Path of a shared data item; skip (or fail under GEOMONO_REQUIRE_DATA=1) when missing."""
    root = data_root()
    path = None if root is None else root.joinpath(*parts)
    if path is None or not path.exists():
        msg = f"shared data not found: {'/'.join(parts)} (set GEOMONO_DATA or clone beside ../shared)"
        if os.environ.get("GEOMONO_REQUIRE_DATA") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


@pytest.fixture
def kitti_object_root() -> Path:
    """``kitti_object/training``: 16 real KITTI frames with labels and calib."""
    return require_data("kitti_object", "training")


@pytest.fixture
def kitti_tracking_root() -> Path:
    """``kitti_tracking/training``: three frames of sequence 0001 with labels and calib."""
    return require_data("kitti_tracking", "training")


@pytest.fixture
def yud_root() -> Path:
    """York Urban DB, training split."""
    return require_data("yud")


@pytest.fixture
def odometry_root() -> Path:
    """KITTI odometry poses and a few frames."""
    return require_data("kitti_odometry")


@pytest.fixture
def dashcam_root() -> Path:
    """Udacity dashcam clips and chessboard images."""
    return require_data("dashcam")


def run_cli(*args, cwd: Path | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run ``python -m geomono ARGS`` in a subprocess with this checkout first on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-m", "geomono", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def copy_kitti_frames(src: Path, dst: Path, stems, subs=("image_2", "calib", "label_2")) -> Path:
    """Copy frames ``stems`` of the KITTI object root ``src`` (PNG images, calib and label files) into ``dst``.

    Each folder of ``subs`` is made in ``dst`` (empty where no stem is copied); returns ``dst``.
    """
    import shutil

    for sub in subs:
        (dst / sub).mkdir(parents=True, exist_ok=True)
        for stem in stems:
            name = f"{stem}.png" if sub == "image_2" else f"{stem}.txt"
            shutil.copy(src / sub / name, dst / sub / name)
    return dst


def record_plot_calls(monkeypatch) -> list:
    """Record every ``Axes.plot`` call as ``(axes, args, kwargs)`` (still drawn); the list fills as they come.

    Read an axes' labels after the figure is made: they are often set after its lines.
    """
    import matplotlib.axes

    drawn = []
    plot = matplotlib.axes.Axes.plot
    monkeypatch.setattr(matplotlib.axes.Axes, "plot", lambda ax, *a, **k: drawn.append((ax, a, k)) or plot(ax, *a, **k))
    return drawn


def terminate_after_rows(args, csv_path: Path, rows: int, timeout: float = 120) -> int:
    """Run ``python -m geomono ARGS``, SIGTERM it once ``csv_path`` holds more than ``rows`` lines; its exit code.

    The command must write ``csv_path`` row by row (synth's and perturb's ``attitude.csv``).
    """
    import signal
    import time

    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO_ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen(
        [sys.executable, "-m", "geomono", *map(str, args)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if csv_path.is_file() and len(csv_path.read_text().splitlines()) > rows:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    return proc.wait(timeout=60)


@pytest.fixture
def cli():
    """``cli(*args)`` runs ``python -m geomono`` in a subprocess (see :func:`run_cli`)."""
    return run_cli


@pytest.fixture(autouse=True)
def _seed_torch_in_detector_tests(request):
    """``torch.manual_seed(0)`` before each test of ``tests/detector/``; torch's random state restored after it.

    Networks built there (``CenterNet3D(...)``, ``AttitudeNet(...)``) draw their initial weights, and test
    inputs ``torch.randn(...)``, from torch's global generator: seeding it makes their outcome the same on every
    run and in any order. A test that seeds on its own overrides this. (It lives here, not in a
    ``tests/detector/conftest.py``: a second module named ``conftest`` would shadow ``from conftest import``.)
    """
    if "detector" not in Path(request.node.path).relative_to(Path(__file__).parent).parts[:1]:
        yield
        return
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        yield
