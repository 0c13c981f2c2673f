"""Command-line inputs: image files, folders of images, KITTI object roots -> frames to process.

A KITTI object root is a folder with ``image_2/`` and ``calib/``; its images pair with calib files
by stem, whatever the stem (``000123``, ``000123_4``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from geomono.errors import InputError
from geomono.images import IMAGE_SUFFIXES


@dataclass(frozen=True)
class FrameInput:
    """One image to process.

    Attributes
    ----------
    frame : str
        The file's stem (``000123``).
    image_path : Path
    calib_path : Path or None
        The frame's own KITTI calib when it comes from a KITTI root and the file exists, or a KITTI odometry
        sequence's ``calib.txt`` for the frames of its ``image_2/`` (else ``image_0/``) folder.
    root : Path or None
        The KITTI root the frame belongs to, if any.
    """

    frame: str
    image_path: Path
    calib_path: Path | None = None
    root: Path | None = None

    @property
    def missing_calib(self) -> Path | None:
        """The calib file a KITTI root's frame should have and lacks, else None."""
        if self.root is None or self.calib_path is not None:
            return None
        return self.root / "calib" / f"{self.frame}.txt"


def is_kitti_root(path: Path) -> bool:
    """True for a folder with ``image_2/`` and ``calib/``."""
    return path.is_dir() and (path / "image_2").is_dir() and (path / "calib").is_dir()


def list_images(folder: Path) -> list[Path]:
    """Image files directly in a folder, sorted by name; a broken link with an image's name is one too.

    (A dangling link was left out silently: a frame missing from every output with exit 0. Kept, it fails to
    read like any unreadable image, and the command names it.)
    """
    return sorted(
        p
        for p in folder.iterdir()
        if p.suffix.lower() in IMAGE_SUFFIXES and (p.is_file() or (p.is_symlink() and not p.exists()))
    )


def sequence_camera_folder(path: Path) -> Path:
    """A KITTI odometry sequence's camera folder: its ``image_2/`` where there is one, else its ``image_0/``."""
    return path / "image_2" if (path / "image_2").is_dir() else path / "image_0"


def refuse_two_images_of_a_frame(folder: Path, images: list[Path]) -> None:
    """InputError when two of ``images`` (in ``folder``) share a stem: ``000001.jpg`` and ``000001.png``.

    A KITTI root names a frame by its stem: both would be one row of ``attitude.csv`` (written twice by
    ``perturb``, which every reader refuses; scored twice against one row by ``compare``).
    """
    seen: set[str] = set()
    twice: set[str] = set()
    for p in images:
        (twice if p.stem in seen else seen).add(p.stem)
    if twice:
        raise InputError(f"{folder}: two images of the frame {min(twice)!r}; keep one")


def expand_inputs(inputs: list[str | Path]) -> list[FrameInput]:
    """Expand command-line INPUTs into frames, in input order (folders sorted by name).

    A folder without images of its own stands for those of its ``image_2/`` (else ``image_0/``) folder, with its
    ``calib.txt`` (a KITTI odometry sequence) as their calib when there is one.

    Raises
    ------
    InputError
        For a path that does not exist, a file that is not an image, or no image at all.
    """
    frames: list[FrameInput] = []
    for item in inputs:
        path = Path(item)
        if not path.exists():
            raise InputError(f"{path}: no such file or folder")
        if is_kitti_root(path):
            for img in list_images(path / "image_2"):
                calib = path / "calib" / f"{img.stem}.txt"
                frames.append(FrameInput(img.stem, img, calib if calib.is_file() else None, path))
        elif path.is_dir():
            images, calib = list_images(path), None
            sub = sequence_camera_folder(path)  # (as run reads a sequence)
            if not images and sub.is_dir():
                images = list_images(sub)
                # its calib.txt is the frames' own calib, as in run and calibrate (it was ignored: a 70-degree view
                # assumed, other angles and boxes at wrong depths; session 35's QA)
                calib = path / "calib.txt" if (path / "calib.txt").is_file() else None
            if not images:
                raise InputError(f"{path}: folder holds no images")
            frames.extend(FrameInput(p.stem, p, calib) for p in images)
        else:
            if path.suffix.lower() not in IMAGE_SUFFIXES:
                raise InputError(f"{path}: not an image file (expected one of {', '.join(IMAGE_SUFFIXES)})")
            frames.append(FrameInput(path.stem, path))
    if not frames:  # only KITTI roots with an empty image_2/ come here
        raise InputError(f"no input images in {', '.join(str(i) for i in inputs) or 'the inputs'}")
    return frames
