"""Frame sources and video writing (PyAV).

Sources (:func:`open_source`): video files (mp4, avi, mkv, mov ...; timestamps from the container's
presentation times, not from a frame count), folders of images (times from a nominal rate), and KITTI
odometry sequence folders (``image_2/`` or ``image_0/`` plus ``times.txt``; the frame number is the file
name). Every source yields :class:`Frame` objects; a corrupt or truncated input yields what can be
decoded and its :class:`SourceReport` says what could not.

Writing: :class:`VideoWriter` (H.264 in mp4, ``yuv420p``; odd frame sizes are padded).
Frames are (H, W, 3) uint8 BGR as everywhere in geomono.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from geomono.errors import GeomonoError, ImageReadError, InputError, VideoError, first_names, read_text

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm", ".mpg", ".mpeg", ".ts")
#: Rate given to a folder of images when none is known, Hz (KITTI's cameras run at 10 Hz).
DEFAULT_IMAGE_FOLDER_FPS = 10.0
#: How a run numbers a video's frames (``run.json``): by their time at the nominal rate, a lost frame's number left out.
FRAME_NUMBERING = "video time"
#: The same on the grid of the frames' own typical spacing, for a video whose nominal rate is a multiple of it
#: (:class:`VideoSource`).
FRAME_NUMBERING_OWN_GRID = "video time at the frames' typical spacing"
#: The largest frame side libx264 encodes, px (a larger one fails to open the encoder).
MAX_VIDEO_SIDE_PX = 16384
#: Frames whose presentation times decide a video's typical spacing (:func:`_typical_grid_step`).
GRID_PROBE_FRAMES = 64


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    index : int
        Frame number in the source (decode order of a video, position in a folder, the file number of
        a KITTI sequence), 0-based.
    t_s : float
        Presentation time, seconds from the start of the source.
    image : (H, W, 3) uint8 BGR
    name : str
        ``NNNNNN`` (the index) for videos, the file's stem for images.
    path : Path or None
        The frame's own image file (image folders, KITTI sequences); None for a video's frames.
    """

    index: int
    t_s: float
    image: np.ndarray
    name: str
    path: Path | None = None


@dataclass(frozen=True)
class SourceReport:
    """What a source could and could not decode (so far).

    Attributes
    ----------
    frames_read : int
        Frames decoded, selected or not.
    frames_failed : int
        Frames that could not be decoded: unreadable images, corrupt packets, and frames the container
        announces but that never came (a truncated file).
    frames_expected : int or None
        Frames the container or folder announces.
    errors : tuple of str
        One message per failure (at most the first 50 kept).
    """

    frames_read: int
    frames_failed: int
    frames_expected: int | None
    errors: tuple[str, ...]


def selected(index: int, start: int, stride: int) -> bool:
    """True when frame ``index`` is in the selection ``start, start + stride, ...``."""
    return index >= start and (index - start) % stride == 0


class FrameSource:
    """Base of the frame sources; iterate with :meth:`frames`.

    Attributes
    ----------
    path : Path
    kind : str (``video``, ``images``, ``kitti_sequence``)
    fps : float, nominal frame rate, Hz.
    frames_expected : int or None
    frame_numbering : str, how a run numbers its frames (:data:`FRAME_NUMBERING` or
        :data:`FRAME_NUMBERING_OWN_GRID`)
    calib_path : Path or None, the source's own calib file (KITTI sequences; a KITTI root's first frame's,
        :func:`frame_calibs`).
    frame_calib_paths : dict or None, ``{stem: calib file}`` of a KITTI root whose frames' calibs differ
        (set by :meth:`own_calib`): each of those frames has its own camera.
    pixel_aspect : float, the width of a stored pixel over its height (a video's sample aspect ratio; 1 for
        square pixels and for images).
    camera : int or None, the KITTI camera of an ``image_N/`` folder's frames (:func:`geomono.kitti.camera_of_image`).
    """

    kind = "?"
    pixel_aspect = 1.0
    camera: int | None = None
    #: How its frames are numbered (``run.json``'s ``frame_numbering``; a resume must find the same)
    frame_numbering = FRAME_NUMBERING

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.fps = DEFAULT_IMAGE_FOLDER_FPS
        self.frames_expected: int | None = None
        self.calib_path: Path | None = None
        self.frame_calib_paths: dict[str, Path] | None = None
        self._last_wanted: int | None = None
        self._frame_calib_root: Path | None = None  # a KITTI root whose per-frame calibs may hold the camera
        self._read = 0
        self._failed = 0
        self._errors: list[str] = []

    def _indexed(self) -> list[tuple[int, float, Path]]:
        """``(index, t_s, file)`` of every frame that has its own file (image folders); none for a video."""
        return []

    def _error(self, message: str, count: int = 1) -> None:
        self._failed += count
        if len(self._errors) < 50:
            self._errors.append(message)

    def own_calib(self, start: int = 0, stride: int = 1, max_frames: int | None = None) -> Path | None:
        """The source's own calib file: ``calib_path``, else its KITTI root's first frame's.

        The per-frame files are read on the first call only (:func:`frame_calibs`), so a run given
        ``--calib``, ``--intrinsics`` or ``--fov-deg`` never reads them; where they differ,
        ``frame_calib_paths`` names each frame's. Only the files of the frames that ``start``, ``stride``
        and ``max_frames`` select must be readable.
        """
        if self._frame_calib_root is not None:
            root, self._frame_calib_root = self._frame_calib_root, None
            indexed = self._indexed()  # (a KITTI sequence selects by frame number, a folder by position)
            chosen = [path.stem for index, _, path in indexed if selected(index, start, stride)]
            stems = [path.stem for _, _, path in indexed]
            # the frames past --max-frames: a run reaches them when a selected image fails to decode
            past = set(chosen[max_frames:]) if max_frames is not None else set()
            self.calib_path, self.frame_calib_paths = frame_calibs(root, stems, set(chosen[:max_frames]), past)
        return self.calib_path

    def calib_files_unread(self) -> list[Path]:
        """The source's own calib files, found without reading them: what an intrinsics flag replaces.

        A KITTI sequence's ``calib.txt``, or the ``calib/`` files of a KITTI root's frames; none for a video.
        """
        if self._frame_calib_root is None:
            return [self.calib_path] if self.calib_path is not None else []
        folder = self._frame_calib_root / "calib"
        if not folder.is_dir():
            return []
        named = (folder / f"{path.stem}.txt" for _, _, path in self._indexed())
        return [calib for calib in named if calib.is_file()]

    def report(self) -> SourceReport:
        """Decoding report of the frames iterated so far."""
        return SourceReport(self._read, self._failed, self.frames_expected, tuple(self._errors))

    def _iter_all(self, want) -> Iterator[tuple[int, float, np.ndarray | None, str, Path | None]]:
        """``(index, t_s, image or None outside the selection, name, the frame's own file or None)`` of every frame."""
        raise NotImplementedError

    def frames(self, start: int = 0, stride: int = 1, max_frames: int | None = None) -> Iterator[Frame]:
        """Yield the selected frames: indices ``start, start + stride, ...``, at most ``max_frames``.

        Frames outside the selection are decoded (a video cannot skip) but not converted.
        """
        if start < 0 or stride < 1 or (max_frames is not None and max_frames < 0):
            raise InputError(f"bad frame selection: start={start} stride={stride} max_frames={max_frames}")
        if max_frames == 0:
            return
        count = 0
        # the last frame the selection can reach: frames a truncated file lacks past it are not the run's loss
        self._last_wanted = None if max_frames is None else start + stride * (max_frames - 1)
        gen = self._iter_all(lambda i: selected(i, start, stride))
        try:
            for index, t_s, image, name, path in gen:
                if image is None:
                    continue
                yield Frame(index, t_s, image, name, path)
                count += 1
                if max_frames is not None and count >= max_frames:
                    return
        finally:
            gen.close()

    def estimated_count(self, start: int = 0, stride: int = 1, max_frames: int | None = None) -> int | None:
        """Number of frames :meth:`frames` should yield, from the announced count (None if unknown)."""
        if self.frames_expected is None:
            return max_frames
        n = max(0, math.ceil((self.frames_expected - start) / stride))
        return n if max_frames is None else min(n, max_frames)


class VideoSource(FrameSource):
    """A video file decoded with PyAV; times are the frames' presentation times minus the stream's start."""

    kind = "video"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        import av

        if not self.path.is_file():
            raise InputError(f"{self.path}: no such video file")
        try:
            with av.open(str(self.path)) as container:
                if not container.streams.video:
                    raise VideoError(f"{self.path}: no video stream")
                stream = container.streams.video[0]
                rate = stream.average_rate or stream.guessed_rate
                self.fps = float(rate) if rate else 25.0
                # The frame grid for numbering: the stream's nominal rate (r_frame_rate). An mp4's average rate is
                # frames over duration, which a gap in the recording pulls off the grid.
                grid = stream.guessed_rate or rate
                self.grid_fps = float(grid) if grid else self.fps
                probed_s = _probe_times_s(container, stream)
                step = _typical_grid_step(probed_s, self.grid_fps)
                if step > 1:
                    # FFmpeg guesses the nominal rate as the coarsest one that holds the first frames' timestamps,
                    # so one frame off a 30 fps video's grid (half a frame early) makes it 60, and every frame's
                    # number was doubled (0, 2, 4, ...): the frames' own spacing is the grid then
                    self.grid_fps /= step
                    self.frame_numbering = FRAME_NUMBERING_OWN_GRID
                self.frames_expected = int(stream.frames) or None
                # Without a count, frames over a duration at the nominal rate; where the first frames leave its grid
                # (a variable-rate mkv, whose nominal rate is no frame rate: 60 frames at 10-30 fps announced 120,
                # and the progress bar stopped at half), at their mean rate. (On the grid the nominal rate is exact:
                # a mean over rounded timestamps would miscount a long video and report frames missing.)
                count_fps = (None if _on_grid(probed_s, self.grid_fps) else _mean_rate(probed_s)) or self.fps
                if self.frames_expected is None and stream.duration and stream.time_base:
                    self.frames_expected = int(round(float(stream.duration * stream.time_base) * count_fps)) or None
                tagged = _tag_duration_s(stream.metadata.get("DURATION") or stream.metadata.get("duration"))
                if self.frames_expected is None and tagged:
                    # Matroska's per-track DURATION tag: the container's duration is the longest track's, and an
                    # audio track outlasting the video read as missing (failed) frames
                    self.frames_expected = int(round(tagged * count_fps)) or None
                if self.frames_expected is None and container.duration:
                    # Matroska and WebM give neither a frame count nor a stream duration, only the container's
                    # (microseconds): without it a truncated file's missing frames went unreported
                    self.frames_expected = int(round(container.duration / 1e6 * count_fps)) or None
                self.width, self.height = stream.codec_context.width, stream.codec_context.height
                # anamorphic video (DV, broadcast MPEG-2: 720x540 shown 16:9) stores pixels wider than tall
                sar = stream.sample_aspect_ratio or stream.codec_context.sample_aspect_ratio
                if sar is not None and sar.numerator > 0 and sar.denominator > 0:
                    self.pixel_aspect = float(sar)
        except av.FFmpegError as exc:
            raise VideoError(f"{self.path}: cannot open video ({exc})") from None

    def _iter_all(self, want):
        import av

        container = av.open(str(self.path))
        try:
            stream = container.streams.video[0]
            # slice threads: frame threads conceal a damaged packet differently from run to run (a damaged video
            # gave other records each time, and a resumed run no longer equalled an uninterrupted one)
            stream.thread_type = "SLICE"
            tb = stream.time_base
            t0 = stream.start_time or 0
            index = 0  # the next frame's number
            regular = True  # every frame so far on the nominal rate's grid
            decoded_count = 0
            last_t_s = None  # the last decoded frame's time

            def emit(frame):
                nonlocal index, regular, decoded_count, last_t_s
                decoded_count += 1
                if frame.pts is not None and tb is not None:
                    t_s = float((frame.pts - t0) * tb)
                    if regular:
                        # On a constant-rate video a frame's number is its time at the nominal rate, so a frame lost
                        # to decoding (or dropped when it was recorded) leaves its number out, as a folder's
                        # unreadable image does: later numbers, label files and --start/--stride still name the
                        # video's frames (threaded decoding reports a corrupt packet a few frames late, so the
                        # count of errors cannot place the gap). Off that grid (a variable-rate video) frames are
                        # numbered in order from there on.
                        position = t_s * self.grid_fps  # frame 0 at the stream's start, as t_s
                        number = int(round(position))
                        if abs(position - number) <= 0.2 and number >= index:
                            index = number
                        else:
                            regular = False
                else:
                    t_s = index / self.fps
                    if index == 0:
                        self._errors.append("frames carry no timestamps: times from the nominal rate")
                self._read += 1
                last_t_s = t_s
                item = (index, t_s, _upright(frame) if want(index) else None, f"{index:06d}", None)
                index += 1
                return item

            packets = container.demux(stream)
            while True:
                try:
                    packet = next(packets)
                except StopIteration:
                    break
                except av.FFmpegError as exc:
                    self._error(f"demuxing stopped after {decoded_count} frames: {exc}", 0)
                    break
                try:
                    decoded = packet.decode()
                except av.FFmpegError as exc:
                    at = "" if packet.pts is None or tb is None else f" at {float((packet.pts - t0) * tb):.3f} s"
                    # with frame threads the error comes a few packets after the corrupt one: no pts is claimed
                    self._error(
                        f"a packet could not be decoded (reported{at}; the lost frame may be a few earlier): {exc}"
                    )
                    continue
                for frame in decoded:
                    yield emit(frame)
            if self.frames_expected is not None and decoded_count < self.frames_expected:
                # Frames whose times the decoded ones skip were dropped when it was recorded (or lost to a decoding
                # error, counted already), not missing from the file (a variable-rate or gappy recording read as
                # "truncated or corrupt"): missing are those announced past the last decoded frame's time.
                span = 0 if last_t_s is None else int(round(last_t_s * self.fps)) + 1
                end = self.frames_expected
                if self._last_wanted is not None:  # --max-frames: only the frames it could have reached
                    end = min(end, self._last_wanted + 1)
                missing = end - max(span, decoded_count + self._failed)
                if missing > 0:
                    self._error(
                        f"decoded {decoded_count} of the {self.frames_expected} frames the container announces "
                        "(truncated or corrupt file)",
                        missing,
                    )
        finally:
            container.close()


def _tag_duration_s(text) -> float | None:
    """Seconds of a Matroska ``DURATION`` tag (``HH:MM:SS.fffffffff``), None if absent or unreadable."""
    if not isinstance(text, str):
        return None
    try:
        h, m, sec = text.strip().split(":")
        seconds = int(h) * 3600 + int(m) * 60 + float(sec)
    except ValueError:
        return None
    return seconds if math.isfinite(seconds) and seconds > 0 else None


def _upright(frame) -> np.ndarray:
    """A decoded frame as BGR, turned as its display matrix says (a phone's portrait recording is stored sideways).

    PyAV's ``rotation`` is the matrix's counter-clockwise angle; ``np.rot90`` turns counter-clockwise. Read as
    stored, such a video gave valid but meaningless angles.
    """
    image = frame.to_ndarray(format="bgr24")
    k = int(round((getattr(frame, "rotation", 0) or 0) / 90.0)) % 4
    return np.ascontiguousarray(np.rot90(image, k)) if k else image


def _probe_times_s(container, stream) -> np.ndarray:
    """The distinct presentation times, s, of a video's first :data:`GRID_PROBE_FRAMES` packets, sorted.

    Packets come in decoding order; a damaged file gives what demuxed before the damage.
    """
    import av

    tb = stream.time_base
    if tb is None:
        return np.zeros(0)
    pts = []
    try:
        for packet in container.demux(stream):
            if packet.pts is not None:
                pts.append(packet.pts)
            if len(pts) >= GRID_PROBE_FRAMES:
                break
    except av.FFmpegError:  # a damaged file: its frames are numbered as they decode
        pass
    return np.unique(np.asarray(pts, dtype=np.float64)) * float(tb)


def _typical_grid_step(times_s: np.ndarray, grid_fps: float) -> int:
    """The probed frames' median spacing in steps of the ``grid_fps`` grid, rounded, at least 1.

    The frames are :func:`_probe_times_s`'s. Frames dropped when the video was recorded leave the median at 1
    unless they are most of them.
    """
    gaps = np.diff(times_s) * grid_fps
    if len(gaps) < 2 or not grid_fps > 0:
        return 1
    return max(1, int(round(float(np.median(gaps)))))


def _on_grid(times_s: np.ndarray, grid_fps: float) -> bool:
    """Whether every probed frame (:func:`_probe_times_s`) is within 0.2 frame of the ``grid_fps`` grid from the first.

    The tolerance is the decoder's, which numbers such frames by their time.
    """
    position = (times_s - times_s[:1]) * grid_fps
    return bool(np.all(np.abs(position - np.round(position)) <= 0.2))


def _mean_rate(times_s: np.ndarray) -> float | None:
    """Frames per second over the probed frames' span (:func:`_probe_times_s`), None for fewer than 3 frames."""
    if len(times_s) < 3 or not times_s[-1] > times_s[0]:
        return None
    return (len(times_s) - 1) / float(times_s[-1] - times_s[0])


class ImageFolderSource(FrameSource):
    """A folder of images in name order; ``t_s = position / fps``."""

    kind = "images"

    def __init__(
        self,
        path: Path,
        fps: float | None = None,
        images: list[Path] | None = None,
        frame_calib_root: Path | None = None,
    ) -> None:
        super().__init__(path)
        from geomono.inputs import list_images

        self._frame_calib_root = frame_calib_root  # a KITTI root: its frames' calibs may hold the camera
        self.images = images if images is not None else list_images(self.path)
        if not self.images:
            raise InputError(f"{self.path}: folder holds no images")
        self.fps = float(fps) if fps else DEFAULT_IMAGE_FOLDER_FPS
        self.frames_expected = len(self.images)
        from geomono.kitti import camera_of_image

        self.camera = camera_of_image(self.images[0])  # a KITTI image_N/ folder's camera N (its P<N> offset)

    def _indexed(self) -> list[tuple[int, float, Path]]:
        return [(i, i / self.fps, p) for i, p in enumerate(self.images)]

    def frame_names(self) -> dict[int, str]:
        """``{index: the image's stem}`` of every frame (a resume checks that the folder still holds its frames)."""
        return {index: path.stem for index, _, path in self._indexed()}

    def _iter_all(self, want):
        from geomono.images import read_image

        for index, t_s, path in self._indexed():
            if not want(index):
                continue  # images are independent: no need to read frames outside the selection
            try:
                image = read_image(path)
            except ImageReadError as exc:
                self._error(str(exc))
                continue
            self._read += 1
            yield index, t_s, image, path.stem, path


class KittiSequenceSource(ImageFolderSource):
    """A KITTI odometry sequence folder: ``image_2/`` (else ``image_0/``), ``times.txt``, optional ``calib.txt``.

    The frame number is the file's number (``000435.png`` -> 435) and its time is line 436 of ``times.txt``.
    """

    kind = "kitti_sequence"

    def __init__(self, path: Path) -> None:
        from geomono.inputs import list_images, sequence_camera_folder

        path = Path(path)
        folder = sequence_camera_folder(path)
        images = list_images(folder) if folder.is_dir() else []
        if not images:
            raise InputError(f"{path}: KITTI sequence without images in image_2/ or image_0/")
        super().__init__(path, images=images)
        self.times_s = read_times(path / "times.txt")
        self.calib_path = path / "calib.txt" if (path / "calib.txt").is_file() else None
        self._frame_calib_root = None if self.calib_path is not None else path
        if len(self.times_s) > 1:
            step = float(np.median(np.diff(self.times_s)))
            if not step > 0:  # equal or falling times would give an infinite or negative frame rate
                raise InputError(f"{path / 'times.txt'}: the times must increase (median step {step:g} s)")
            self.fps = 1.0 / step
        self.frames_expected = None  # sparse folders are common; count from the files
        # by frame number, not by name: 10, 13, 8, 9 of unpadded names ran out of order (a resume then refused them)
        self._items = sorted(((*frame_time(p, self.times_s), p) for p in images), key=lambda item: item[0])
        self.frames_expected = len(self._items)

    def _indexed(self):
        return self._items

    def estimated_count(self, start: int = 0, stride: int = 1, max_frames: int | None = None) -> int | None:
        """Number of selected frames (exact: the file names are known)."""
        n = sum(selected(i, start, stride) for i, _, _ in self._items)
        return n if max_frames is None else min(n, max_frames)


def frame_calibs(
    root: Path, stems: list[str], needed: set[str] | None = None, reachable: set[str] = frozenset()
) -> tuple[Path | None, dict[str, Path] | None]:
    """A KITTI root's frame calibs (``calib/<stem>.txt`` of ``stems``): the first file, and where they differ each's.

    Only the files of the ``needed`` stems (default: every stem; a run's selected frames) are read, and each
    must hold a camera: an unreadable one is an InputError (CalibFormatError), as in ``geomono attitude``.
    ``geomono synth`` writes one file per frame, all alike: ``(first, None)``, one camera. A KITTI object
    root mixes recording days: ``(first, {stem: file})``, and each frame gets its own camera (the contract's
    per-frame calib), said once on stderr: the smoothing still takes the frames as one drive. ``first`` is
    the first needed stem's file; frames without one get its camera (named once on stderr). Where no needed
    stem has a file, the first readable file of the others gives it; none: ``(None, None)``. The files of
    the ``reachable`` stems (frames a run may still reach) count for "differ" where they can be read; one
    that cannot puts the frames in the per-frame map too, so that a run reaching it skips that frame and
    names it.
    """
    from geomono.cli.common import warn_once
    from geomono.errors import GeomonoError
    from geomono.kitti import intrinsics_from_calib, projection_matrix, read_calib

    def camera_matrix(f: Path) -> np.ndarray:
        calib = read_calib(f)
        intrinsics_from_calib(f, calib=calib)  # a camera at all (the image's size is checked at its frame)
        return projection_matrix(calib, f)

    pairs = [(stem, root / "calib" / f"{stem}.txt") for stem in stems]
    without = [stem for stem, f in pairs if (needed is None or stem in needed) and not f.is_file()]
    pairs = [(stem, f) for stem, f in pairs if f.is_file()]
    mine = [(stem, f) for stem, f in pairs if needed is None or stem in needed]

    def say_without(camera: Path) -> None:
        # geomono attitude warns for such a frame and assumes its camera; a run takes the drive's, said once
        if without:
            shown = first_names(without)
            warn_once(
                f"frames-without-calib:{root}",
                f"{root / 'calib'}: {len(without)} frame(s) have no calib file ({shown}): they take the camera of "
                f"{camera}",
            )

    if not mine:
        for _, f in pairs:  # frames without a file of their own: the first readable one's camera
            try:
                camera_matrix(f)
            except GeomonoError:
                continue
            say_without(f)
            return f, None
        return None, None
    say_without(mine[0][1])
    matrices = [camera_matrix(f) for _, f in mine]
    unread = False
    for stem, f in pairs:
        if stem in reachable and not (needed is None or stem in needed):
            try:
                matrices.append(camera_matrix(f))
            except GeomonoError:
                unread = True
    if all(np.allclose(P, matrices[0], rtol=1e-9, atol=1e-9) for P in matrices[1:]):
        return mine[0][1], (dict(pairs) if unread else None)
    warn_once(
        f"frame-calibs:{root}",
        f"{root / 'calib'}: the frames' calib files differ: each frame gets its own camera, but the smoothing "
        "takes the frames as one drive (geomono attitude reads each frame alone)",
    )
    return mine[0][1], dict(pairs)


def frame_time(image: Path, times_s: np.ndarray) -> tuple[int, float]:
    """``(frame number, time s)`` of a KITTI sequence's image: ``000435.png``'s is line 436 of ``times.txt``."""
    if not image.stem.isdigit():
        raise InputError(f"{image}: with a times.txt, images are named by frame number (000123.png)")
    n = int(image.stem)
    if n >= len(times_s):
        raise InputError(f"{image}: frame {n} has no line in times.txt ({len(times_s)} lines)")
    return n, float(times_s[n])


def read_times(path: str | Path, error: type[GeomonoError] = InputError) -> np.ndarray:
    """KITTI ``times.txt``: (N,) float64 seconds, one a line, non-decreasing.

    Image N's time is line N + 1 (:func:`frame_time`), so a blank or comment line inside, which a loose reader
    skips, would shift every image after it: it is refused, as is a time earlier than the one before. Blank
    lines at the end are ignored; a UTF-8 byte-order mark is read past.

    Raises
    ------
    ``error`` (:class:`~geomono.errors.InputError` unless told; ``calib`` raises its PosesError)
        Missing or empty file, a line with other than one number, NaN/inf, or a time earlier than the one
        before; the message names ``file:line``.
    """
    path = Path(path)
    lines = read_text(path, "times file", error).splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise error(f"{path}: times file is empty")
    out = np.empty(len(lines))
    for lineno, line in enumerate(lines, start=1):
        fields = line.split()
        where = f"{path}:{lineno}"
        if len(fields) != 1:
            raise error(f"{where}: expected one time in seconds, got {len(fields)} fields")
        try:
            t = float(fields[0])
        except ValueError:
            raise error(f"{where}: not a number: {fields[0]!r}") from None
        if not math.isfinite(t):
            raise error(f"{where}: NaN or infinity")
        if lineno > 1 and t < out[lineno - 2]:
            raise error(f"{where}: time {t} s is earlier than the line before ({out[lineno - 2]} s)")
        out[lineno - 1] = t
    return out


def is_kitti_sequence(path: Path) -> bool:
    """True for a folder with ``times.txt`` and ``image_2/`` or ``image_0/``."""
    return (
        path.is_dir()
        and (path / "times.txt").is_file()
        and ((path / "image_2").is_dir() or (path / "image_0").is_dir())
    )


def is_video_file(path: Path) -> bool:
    """True for a file whose suffix names a video container."""
    return path.suffix.lower() in VIDEO_SUFFIXES


def open_source(path: str | Path, fps: float | None = None) -> FrameSource:
    """The frame source for a video file, a KITTI sequence folder or a folder of images.

    Parameters
    ----------
    fps : rate of a folder of images, Hz (default :data:`DEFAULT_IMAGE_FOLDER_FPS`); ignored otherwise.

    Raises
    ------
    InputError, VideoError
        For a path that does not exist, is of no known kind, or a video that cannot be opened at all.
    """
    from geomono.inputs import is_kitti_root

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_dir():
        if is_kitti_sequence(path):
            return KittiSequenceSource(path)
        if is_kitti_root(path):
            # a KITTI object root (synth and perturb write one, with preview.png and attitude.csv beside)
            return ImageFolderSource(path / "image_2", fps, frame_calib_root=path)
        if (path / "image_2").is_dir() and not any(p.is_file() for p in path.iterdir()):
            return ImageFolderSource(path / "image_2", fps)
        return ImageFolderSource(path, fps)
    if is_video_file(path):
        return VideoSource(path)
    raise InputError(f"{path}: not a video ({', '.join(VIDEO_SUFFIXES)}) nor a folder of images")


def letterbox(image_bgr: np.ndarray, width: int, height: int) -> np.ndarray:
    """The image scaled to fit ``width x height`` px whole, aspect ratio kept, centred on black.

    Parameters
    ----------
    image_bgr : (H, W, 3) uint8 BGR.
    width, height : size of the result, px.

    Returns
    -------
    (height, width, 3) uint8 BGR.
    """
    import cv2

    h, w = image_bgr.shape[:2]
    scale = min(width / w, height / h)
    new_w, new_h = max(1, min(width, round(w * scale))), max(1, min(height, round(h * scale)))
    interp = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    out = np.zeros((height, width, 3), np.uint8)
    x0, y0 = (width - new_w) // 2, (height - new_h) // 2
    out[y0 : y0 + new_h, x0 : x0 + new_w] = cv2.resize(image_bgr, (new_w, new_h), interpolation=interp)
    return out


#: libx264's thread count, the same on every machine: the encoded bytes depend on it
ENCODER_THREADS = 2


class VideoWriter:
    """Write BGR frames to a video file; use as a context manager.

    Parameters
    ----------
    path : output file (``.mp4``, ``.mkv``, ``.avi``).
    fps : frames per second.
    codec : PyAV codec name (default ``libx264``; ``mpeg4`` when unavailable).
    preset : libx264 speed preset (``ultrafast`` .. ``veryslow``).
    fragmented : write a fragmented mp4 (``frag_keyframe+empty_moov``, a key frame every second),
        playable up to its last complete fragment even when the writing process is killed.
    fit : a frame of another size than the first is scaled into the first one's size with black bars
        (:func:`letterbox`) instead of raising :class:`VideoError`.

    libx264 runs :data:`ENCODER_THREADS` threads: left to the encoder, they follow the machine's CPUs and so do
    the bytes (``geomono synth``'s "same seed, same bytes" failed under ``taskset``).
    """

    def __init__(
        self,
        path: str | Path,
        fps: float,
        codec: str = "libx264",
        crf: int = 23,
        fragmented: bool = False,
        preset: str = "veryfast",
        fit: bool = False,
    ) -> None:
        import av

        self.path = Path(path)
        self.fps = fps
        self.fit = fit
        self._av = av
        options = {"movflags": "frag_keyframe+empty_moov", "flush_packets": "1"} if fragmented else {}
        try:
            self._container = av.open(str(self.path), mode="w", options=options)
        except (OSError, av.FFmpegError) as exc:
            raise VideoError(f"{self.path}: cannot open for writing ({exc})") from None
        rate = Fraction(fps).limit_denominator(1001)
        try:
            self._stream = self._container.add_stream(codec, rate=rate)
            if codec == "libx264":
                self._stream.options = {"crf": str(crf), "preset": preset, "threads": str(ENCODER_THREADS)}
        except (ValueError, av.FFmpegError):
            self._stream = self._container.add_stream("mpeg4", rate=rate)
        self._stream.pix_fmt = "yuv420p"
        if fragmented:  # a key frame (and so a fragment) every second
            self._stream.codec_context.gop_size = max(1, int(round(fps)))
        self._size: tuple[int, int] | None = None
        self._broken = False
        self.frames_written = 0

    def write(self, frame_bgr: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 BGR frame; all frames must share the first one's size (or ``fit``)."""
        h, w = frame_bgr.shape[:2]
        if self._size is None:
            if max(w, h) > MAX_VIDEO_SIDE_PX:
                raise VideoError(f"{self.path}: a {w}x{h} px frame exceeds the encoder's {MAX_VIDEO_SIDE_PX} px a side")
            self._size = (w + w % 2, h + h % 2)
            self._stream.width, self._stream.height = self._size
        if (w + w % 2, h + h % 2) != self._size:
            if not self.fit:
                raise VideoError(f"{self.path}: frame size {w}x{h} differs from the first frame's")
            frame_bgr = letterbox(frame_bgr, *self._size)
            h, w = frame_bgr.shape[:2]
        if w % 2 or h % 2:
            frame_bgr = np.pad(frame_bgr, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_bgr), format="bgr24")
        try:
            for packet in self._stream.encode(frame):
                self._container.mux(packet)
        except (OSError, self._av.FFmpegError):
            self._broken = True  # a failed write (a full disk): close() must not flush into the container
            raise
        self.frames_written += 1

    def close(self) -> None:
        """Flush the encoder and close the file.

        After a failed write only the file is closed: flushing the encoder into a container whose write failed
        crashed the interpreter (SIGSEGV on a full disk, where a one-line error was due).
        """
        if self._container is None:
            return
        container, self._container = self._container, None
        if self._broken:
            try:
                container.close()
            except (OSError, self._av.FFmpegError):
                pass  # the write's own error is the one to report
            return
        for packet in self._stream.encode():
            container.mux(packet)
        container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
