"""Synthetic KITTI-format driving scenes with exact labels and camera attitude (``geomono synth``).

Data flow: :mod:`~geomono.synth.world` (road and scenery) and :mod:`~geomono.synth.scene`
(objects) -> :mod:`~geomono.synth.render` (painter's algorithm with the perturbed camera) ->
:mod:`~geomono.synth.labels` (KITTI fields from the object-id buffer) ->
:mod:`~geomono.synth.generate` (one frame) / :mod:`~geomono.synth.sequence` (a continuous drive)
-> :func:`write_dataset` (a KITTI object root).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from geomono.errors import InputError, whole_frame
from geomono.images import write_png
from geomono.kitti import attitude_csv_row, write_calib, write_labels
from geomono.synth.generate import CameraConfig, Frame, SynthConfig, synth_frame

__all__ = ["CameraConfig", "SynthConfig", "Frame", "synth_frame", "write_dataset", "SynthSummary", "frame_stem"]


@dataclass(frozen=True)
class SynthSummary:
    """What :func:`write_dataset` wrote.

    Attributes
    ----------
    out_dir : the KITTI object root.
    frames : number of frames.
    objects : labelled objects by class (DontCare included).
    """

    out_dir: Path
    frames: int
    objects: dict


def frame_stem(index: int) -> str:
    """The file stem of frame ``index``: six digits, like KITTI."""
    return f"{index:06d}"


KITTI_SUBDIRS = ("image_2", "calib", "label_2", "label_level")
EXTRA_FILES = ("attitude.csv", "video.mp4", "poses.txt", "times.txt", "perturb.csv", "perturb.json", "preview.png")


def prepare_output(out_dir: Path, overwrite: bool) -> None:
    """Create the KITTI folders; refuse a folder that already holds frames unless ``overwrite``.

    With ``overwrite`` the files of a previous run (KITTI folders and the files listed in
    ``EXTRA_FILES``) are removed first, so that no stale frame survives.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"{out_dir}: exists and is not a folder")
    for sub in KITTI_SUBDIRS:  # checked before anything is made (a bare errno, and empty folders left behind)
        if (out_dir / sub).exists() and not (out_dir / sub).is_dir():
            raise InputError(f"{out_dir / sub}: is a file, and the output needs a folder of that name")
    for name in EXTRA_FILES:
        if (out_dir / name).is_dir():
            raise InputError(f"{out_dir / name}: is a folder, and the output writes a file of that name")
    used = [sub for sub in KITTI_SUBDIRS if (out_dir / sub).is_dir() and any((out_dir / sub).iterdir())]
    if used and not overwrite:
        raise InputError(f"{out_dir / used[0]}: not empty; choose a new --out or pass --overwrite")
    theirs = [name for name in EXTRA_FILES if (out_dir / name).exists()]
    if theirs and not overwrite:  # a user's video.mp4 or poses.txt beside empty folders was replaced without a word
        raise InputError(f"{out_dir / theirs[0]}: exists and would be replaced; choose a new --out or pass --overwrite")
    if overwrite:
        for sub in KITTI_SUBDIRS:
            if (out_dir / sub).is_dir():
                for p in (out_dir / sub).iterdir():
                    if p.is_file():
                        p.unlink()
        for name in EXTRA_FILES:
            if (out_dir / name).is_file():
                (out_dir / name).unlink()
    for sub in KITTI_SUBDIRS:
        (out_dir / sub).mkdir(parents=True, exist_ok=True)


def frame_files(out_dir: Path, stem: str) -> list[Path]:
    """A frame's four files: image, calib and both label files."""
    return [out_dir / "image_2" / f"{stem}.png"] + [
        out_dir / sub / f"{stem}.txt" for sub in ("calib", "label_2", "label_level")
    ]


def write_frame(out_dir: Path, stem: str, frame: Frame, calib: dict, png_compression: int = 1) -> None:
    """Write one frame's image, calib and both label files: all of them or, on an error or Ctrl-C, none.

    (A Ctrl-C while the image was written left it without its calib and labels: an image_2 frame of a root
    that ``detect --attitude gt`` refused and plain ``detect`` ran with an assumed camera.)
    """
    written = frame_files(out_dir, stem)
    image = written[0]
    with whole_frame(written):
        write_png(image, frame.image, png_compression)  # (a kill mid-write left a cut PNG)
        write_calib(written[1], calib)
        write_labels(written[2], frame.labels_cam)
        write_labels(written[3], frame.labels_level)


def write_dataset(
    out_dir: str | Path,
    frames: int,
    seed: int,
    cfg: SynthConfig | None = None,
    progress: bool = False,
    sequence: bool = False,
    fps: float = 10.0,
    overwrite: bool = False,
    preview: bool = True,
) -> SynthSummary:
    """Generate ``frames`` frames into a KITTI object root (see ``CONTRACTS.md``, ``geomono synth``).

    Independent frames each have their own scene; with ``sequence`` the frames are one drive and
    ``video.mp4``, ``poses.txt`` and ``times.txt`` are written too. A folder that already holds
    frames is refused unless ``overwrite`` (then the old files are removed first). ``preview``
    writes ``preview.png``: the first four frames with their labels and horizons. The attitude file is written as
    frames are made (one flushed line per frame), so nothing done is lost on a crash.
    """
    cfg = cfg or SynthConfig()
    if frames < 1:
        raise InputError(f"--frames must be >= 1, got {frames}")
    if not (math.isfinite(cfg.sigma_rad) and cfg.sigma_rad >= 0):
        raise InputError(f"--sigma-deg must be >= 0, got {math.degrees(cfg.sigma_rad)}")
    out_dir = Path(out_dir)
    prepare_output(out_dir, overwrite)
    calib = cfg.camera.calib()
    counts: dict[str, int] = {}
    iterator = range(frames)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc="synth", unit="frame")
    if sequence:
        from geomono.synth.sequence import Drive

        drive = Drive(cfg, seed, fps=fps)
        frame_source = drive.frames(frames)
    else:
        drive = None
        frame_source = (synth_frame(cfg, seed, i) for i in range(frames))
    first: list = []
    video = None
    if sequence:
        from geomono.video import VideoWriter

        # fragmented: playable up to its last second when the process is killed, as the other files are complete
        video = VideoWriter(out_dir / "video.mp4", fps, fragmented=True)
    try:
        with open(out_dir / "attitude.csv", "w") as att:
            att.write("frame,pitch_deg,roll_deg\n")
            poses_f = open(out_dir / "poses.txt", "w") if sequence else None
            times_f = open(out_dir / "times.txt", "w") if sequence else None
            try:
                for i, frame in zip(iterator, frame_source):
                    if len(first) < 4:
                        first.append(frame)
                    stem = frame_stem(i)
                    # a Ctrl-C in the video's encoder (the slow step) left the frame's files without its attitude.csv,
                    # poses.txt and times.txt rows: the frame goes, and its rows with it
                    with whole_frame(frame_files(out_dir, stem), (att, poses_f, times_f)):
                        write_frame(out_dir, stem, frame, calib)
                        if sequence:
                            video.write(frame.image)
                            pose = drive.pose_rows[i]
                            poses_f.write(" ".join(f"{v:.6e}" for v in pose) + "\n")
                            times_f.write(f"{drive.times_s[i]:.6e}\n")
                            poses_f.flush()  # frame by frame, as attitude.csv: a killed run's files agree
                            times_f.flush()
                        # the frame's row last: a frame in attitude.csv has every file of its own
                        att.write(attitude_csv_row(stem, frame.pitch_rad, frame.roll_rad))
                        att.flush()
                    for o in frame.labels_cam:
                        counts[o.type] = counts.get(o.type, 0) + 1
            finally:
                if poses_f:
                    poses_f.close()
                    times_f.close()
    finally:
        if video is not None:
            video.close()
    if preview:
        from geomono.synth.preview import write_preview

        write_preview(out_dir / "preview.png", first, cfg.camera.P2)
    return SynthSummary(out_dir, frames, counts)
