"""Pieces shared by the command modules: intrinsics flags, JSON output, warnings."""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from geomono.camera import Intrinsics
from geomono.conventions import DEFAULT_DASHCAM_HFOV_DEG
from geomono.errors import CameraError, InputError, folder_for_file
from geomono.kitti import intrinsics_from_calib


def add_intrinsics_args(parser: argparse.ArgumentParser) -> None:
    """``--calib FILE | --intrinsics fx,fy,cx,cy | --fov-deg H`` (``CONTRACTS.md``)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--calib", metavar="FILE", help="KITTI object calib, odometry calib.txt or a 'geomono intrinsics' file"
    )
    group.add_argument("--intrinsics", metavar="FX,FY,CX,CY", help="pinhole intrinsics in pixels")
    group.add_argument(
        "--fov-deg", type=float, metavar="H", help="horizontal field of view; principal point at the centre"
    )


def check_frame_calibs(args: argparse.Namespace, frames) -> None:
    """Check, before any output, each calib file that gives a frame's ``K`` (:func:`intrinsics_calib`).

    All that can be checked without its image: the camera, ``D:`` and ``image_size:``. For ``geomono attitude``
    and ``detect``: a bad calib of a later frame stopped the run after the earlier frames' output, and
    ``attitude --out`` had emptied an earlier file by then.
    """
    from geomono.kitti import calib_image_size, distortion_from_calib, read_calib

    for path in dict.fromkeys(intrinsics_calib(args, fr.calib_path) for fr in frames):
        if path is None:
            continue
        calib = read_calib(path)
        intrinsics_from_calib(path, calib=calib)
        distortion_from_calib(path, calib)
        calib_image_size(path, calib)


def calib_file_intrinsics(
    path: str | Path,
    width: int,
    height: int,
    what: str = "image",
    flag: str | None = "--calib",
    calib: dict | None = None,
) -> Intrinsics:
    """Intrinsics from a ``--calib`` file (or a frame's own, ``flag`` None) for an image of ``width x height`` px.

    A file that names the size it was calibrated at (``image_size:``, as ``geomono intrinsics`` writes it)
    is scaled to the image when the aspect ratios agree (said once on stderr), and refused otherwise.
    ``what`` names the image in the message ("image", "video"); ``calib``: the file's
    :func:`geomono.kitti.read_calib`, when read already.
    """
    from geomono.kitti import calib_image_size, read_calib

    calib = read_calib(path) if calib is None else calib
    intr = intrinsics_from_calib(path, width, height, calib)
    size = calib_image_size(path, calib)
    if size is not None and (int(size[0]), int(size[1])) != (width, height):
        scaled = rescaled_intrinsics(intr, (int(size[0]), int(size[1])), (width, height))
        if scaled is None:
            raise InputError(
                f"{path}: calibrated for {int(size[0])}x{int(size[1])} px, "
                f"the {what} is {width}x{height} px (another aspect ratio)"
            )
        warn_once(
            f"calib-scaled:{path}:{width}x{height}",
            f"{path}: calibrated at {int(size[0])}x{int(size[1])} px, scaled to {width}x{height} px",
        )
        intr = scaled
    elif size is None and what != "video":  # (a run checks its first frame's camera itself)
        # a KITTI calib names no size: one made for a larger image puts its principal point outside this one
        warn_principal_point_outside(intr, width, height, f"{flag} {path}" if flag else str(path), what)
    return intr


def rescaled_intrinsics(intr: Intrinsics, from_size: tuple[int, int], to_size: tuple[int, int]) -> Intrinsics | None:
    """Intrinsics of an image of ``from_size`` (width, height px) carried to one of ``to_size``.

    Scaled (:meth:`Intrinsics.scaled`) where the two aspect ratios agree within 1 %; None where they do not
    (pixel intrinsics do not carry over to another aspect ratio).
    """
    sx, sy = to_size[0] / from_size[0], to_size[1] / from_size[1]
    if abs(sx - sy) > 0.01 * max(sx, sy):
        return None
    return intr.scaled(sx, sy).with_size(*to_size)


def warn_principal_point_outside(intr: Intrinsics, width: int, height: int, subject: str, where: str) -> None:
    """Warn once when the principal point of ``intr`` lies outside a ``width x height`` px ``where``.

    ``subject`` names the intrinsics in the message (``--intrinsics 700,700,5000,180``).
    """
    if not (0.0 <= intr.cx <= width and 0.0 <= intr.cy <= height):
        warn_once(
            f"pp-outside:{subject}:{width}x{height}",
            f"{subject}: the principal point ({intr.cx:g}, {intr.cy:g}) lies outside the {width}x{height} px "
            f"{where} (a crop can do that; a camera hardly does): check the values",
        )


def _intrinsics_flag(args: argparse.Namespace) -> str:
    """The intrinsics flag given, with its value, as typed (``--fov-deg 60``)."""
    if getattr(args, "calib", None):
        return f"--calib {args.calib}"
    if getattr(args, "intrinsics", None):
        return f"--intrinsics {args.intrinsics}"
    return f"--fov-deg {args.fov_deg:g}"


def same_calib(a: str | Path, b: str | Path) -> bool:
    """Whether two calib files are one file or hold the same bytes (a synth root's frames share one camera)."""
    if same_file(a, b):
        return True
    try:
        return Path(a).read_bytes() == Path(b).read_bytes()
    except OSError:
        return False


def warn_flag_over_calib(args: argparse.Namespace, calib_path: Path | None) -> None:
    """Say once per calib folder that an intrinsics flag replaces a frame's own calib file ``calib_path``.

    Nothing without one, or where ``--calib`` is that very file or a copy of it (:func:`same_calib`). A KITTI
    root's frames have their own cameras: the flag had replaced them without a word.
    """
    if calib_path is None:
        return
    folder = Path(calib_path).parent
    key = f"flag-over-calib:{folder}"
    if key in _warned or (getattr(args, "calib", None) and same_calib(args.calib, calib_path)):
        return  # (said already: the files of every later frame of the folder need not be read and compared)
    warn_once(
        key,
        f"{_intrinsics_flag(args)} gives the camera of every frame: the frames' own calib files ({folder}) are "
        "not read",
    )


def explicit_intrinsics(
    args: argparse.Namespace, width: int, height: int, what: str = "image", check_only: bool = False
) -> Intrinsics | None:
    """Intrinsics given on the command line for an image of ``width x height`` px, or None.

    ``check_only``: only check that the flags and the calib file can be read (the size is a placeholder).
    """
    if getattr(args, "calib", None):
        path = require_file(args.calib, "calib file")
        if check_only:  # (the placeholder size checks no focal length: each image checks its own)
            return intrinsics_from_calib(path)
        return calib_file_intrinsics(path, width, height, what)
    if getattr(args, "intrinsics", None):
        size = (None, None) if check_only else (width, height)  # a placeholder checks no focal length
        try:
            intr = Intrinsics.from_string(args.intrinsics, *size)
        except CameraError as exc:
            raise CameraError(f"--intrinsics {args.intrinsics}: {exc}") from None
        # (a run checks its first frame's camera itself: a folder's other sizes get these values scaled)
        if not check_only and what != "video":
            warn_principal_point_outside(intr, width, height, f"--intrinsics {args.intrinsics}", what)
        return intr
    if getattr(args, "fov_deg", None) is not None:
        try:
            return Intrinsics.from_fov(args.fov_deg, width, height)
        except CameraError as exc:
            raise CameraError(f"--fov-deg {args.fov_deg}: {exc}") from None
    return None


_warned: set[str] = set()


def calib_camera_offset(
    args: argparse.Namespace, calib_path: Path | None, camera: int | None = None
) -> np.ndarray | None:
    """``K^-1 P2[:, 3]`` of the calib that gives the camera (KITTI camera 2's offset from its labels' frame).

    That calib is ``--calib``, else the frame's or source's own ``calib_path`` unless ``--intrinsics`` or
    ``--fov-deg`` gives the camera (the order of :func:`resolve_intrinsics`); None when no calib does. ``camera``:
    the frames' KITTI camera (:func:`geomono.kitti.camera_of_image`), whose ``P<camera>`` is taken where the calib
    has it (an odometry sequence's ``image_0/`` frames: ``P0``).
    """
    from geomono.kitti import calib_camera_offset_m

    path = getattr(args, "calib", None) or calib_path
    if path is None or getattr(args, "intrinsics", None) or getattr(args, "fov_deg", None) is not None:
        return None
    return calib_camera_offset_m(path, camera)


def say(message: str) -> None:
    """Print a line to stderr on its own line, above any progress bar (not onto the bar's line)."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)


def warn_once(key: str, message: str) -> None:
    """Print a warning to stderr once per process (:func:`say`)."""
    if key not in _warned:
        _warned.add(key)
        say(f"geomono: warning: {message}")


def intrinsics_calib(args: argparse.Namespace, calib_path: Path | None = None) -> Path | None:
    """The calib file that gives a frame's ``K``, in :func:`resolve_intrinsics`' order.

    ``--calib``, else the frame's own ``calib_path`` unless ``--intrinsics`` or ``--fov-deg`` gives the camera,
    else None.
    """
    if getattr(args, "calib", None):
        return Path(args.calib)
    if getattr(args, "intrinsics", None) or getattr(args, "fov_deg", None) is not None:
        return None
    return None if calib_path is None else Path(calib_path)


def undistorted(
    args: argparse.Namespace, image: np.ndarray, intr: Intrinsics, calib_path: Path | None = None
) -> np.ndarray:
    """``image`` with the lens distortion of its calib file's ``D:`` line removed, ``K`` kept.

    The calib file is the one that gave ``K`` (:func:`intrinsics_calib`: ``--calib``, else the frame's own
    ``calib_path``; a found calib's ``D:`` line was ignored, so one camera read two ways).
    As ``geomono run`` does (``geomono.runner``): the angles and boxes are those of the pinhole camera ``K``,
    so the lines must be straight first (a still with ``k1 = -0.25`` read its roll 4.6 deg off without). The
    image as it is without a calib file or without a ``D:`` line. The maps are kept per camera
    (:meth:`geomono.images.Undistortion.cached`).
    """
    calib = intrinsics_calib(args, calib_path)
    if calib is None:
        return image
    from geomono.images import Undistortion
    from geomono.kitti import distortion_from_calib

    d = distortion_from_calib(calib)
    if d is None:
        return image
    h, w = image.shape[:2]
    return Undistortion.cached(intr.K, d, w, h)(image)


def resolve_intrinsics(
    args: argparse.Namespace,
    width: int,
    height: int,
    calib_path: Path | None = None,
    what: str = "image",
    missing_calib: Path | None = None,
) -> Intrinsics:
    """Intrinsics for one frame: the flags, else the frame's own calib, else an assumed field of view.

    A flag over a frame's own calib file is said once (:func:`warn_flag_over_calib`); an assumed camera is
    announced once on stderr and marked ``assumed``; ``missing_calib`` (the calib file
    a KITTI root's frame lacks) is named in a warning of its own, once per calib folder. A calib file, ``--calib``
    or the frame's own, made for another image size is scaled or refused (:func:`calib_file_intrinsics`).
    """
    intr = explicit_intrinsics(args, width, height, what)
    if intr is not None:
        warn_flag_over_calib(args, calib_path)
        return intr
    if calib_path is not None:
        # read as a --calib file is: one from geomono intrinsics made at another size is scaled (its image_size
        # line was ignored, and a 640x360 frame with a 1280x720 calibration read pitch 9.3 deg for 1.2, valid)
        return calib_file_intrinsics(calib_path, width, height, what, flag=None)
    assumed = (
        f"assuming a {DEFAULT_DASHCAM_HFOV_DEG:g} degree horizontal field of view with the principal point at the "
        "image centre"
    )
    if missing_calib is not None:  # said once per calib folder: a root without calibs has thousands of frames
        warn_once(
            f"missing-calib:{missing_calib.parent}",
            f"{missing_calib}: no such calib file for this frame: {assumed} (for it and any other frame of "
            f"{missing_calib.parent} without one)",
        )
    else:
        warn_once("assumed-intrinsics", f"no intrinsics given (--calib, --intrinsics or --fov-deg): {assumed}")
    return Intrinsics.from_fov(DEFAULT_DASHCAM_HFOV_DEG, width, height)


def _clean(obj):
    """Replace NaN/inf floats by None, recursively, so that the JSON is strict."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def dumps_json(obj, **kwargs) -> str:
    """Strict JSON (no NaN) of a record."""
    return json.dumps(_clean(obj), allow_nan=False, **kwargs)


class RecordLines:
    """JSON records, one a line, into a file (each line whole or not at all) or onto stdout (``path`` None).

    A write that fails (a full disk) is an :class:`~geomono.errors.OutputError` naming the output and how many of
    the ``total`` images' records it holds: the file ends with its last whole line (it was left with a torn one, the
    error naming no file). Opened and closed as a context manager.
    """

    def __init__(self, path: str | Path | None, total: int) -> None:
        self.path, self.total, self.written = path, total, 0
        self._file = None

    def __enter__(self) -> RecordLines:
        if self.path is not None:
            self._file = open(self.path, "wb", buffering=0)  # noqa: SIM115 (closed by __exit__)
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            self._file.close()

    def write(self, record: dict) -> None:
        """One record as a line, flushed."""
        from geomono.errors import OutputError, append_whole_line

        line = dumps_json(record) + "\n"
        try:
            if self._file is None:
                sys.stdout.write(line)
                sys.stdout.flush()
            else:
                append_whole_line(self._file, line, self.path)
        except BrokenPipeError:  # (the reader left: main stops quietly)
            raise
        except OSError as exc:  # (a full disk; on stdout a part of the line may be out already)
            why, n = exc.strerror or exc, f"{self.written} of {self.total} image(s)"
            raise OutputError(
                f"stdout: cannot write ({why}) after the records of {n}"
                if self._file is None
                else f"{self.path}: cannot write ({why}); it holds the whole records of {n}"
            ) from None
        self.written += 1


def write_json(path: str | Path, obj) -> None:
    """Write a strict, indented JSON file, whole or not at all (:func:`geomono.errors.write_file_atomic`)."""
    from geomono.errors import write_file_atomic

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_file_atomic(path, dumps_json(obj, indent=2) + "\n")


def _int_at_least(text: str, low: int) -> int:
    """``int(text)`` if it is at least ``low``, else argparse's usage error."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """An argparse ``type`` for seeds and counts: an integer >= 0 (numpy's seeds cannot be negative)."""
    return _int_at_least(text, 0)


def positive_int(text: str) -> int:
    """An argparse ``type`` for counts that must be at least one (bands, hypotheses)."""
    return _int_at_least(text, 1)


#: torch seeds a generator with a 64-bit integer: a larger --seed ended in "Overflow when unpacking long long"
TORCH_SEED_LIMIT = 2**63


def torch_seed(text: str) -> int:
    """An argparse ``type`` for the seed of a torch training: an integer in [0, 2**63)."""
    value = _int_at_least(text, 0)
    if value >= TORCH_SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"expected an integer below 2**63 (a torch seed), got {value}")
    return value


#: The most threads or processes a ``--threads`` / ``--workers`` flag asks for: 99999999999 overflowed torch's
#: setter (a traceback) and 40000 threads crashed OpenMP (a segfault).
MAX_PARALLEL = 1024


def thread_count(text: str) -> int:
    """An argparse ``type`` for ``--threads`` and ``--workers``: an integer in ``0..MAX_PARALLEL``."""
    value = _int_at_least(text, 0)
    if value > MAX_PARALLEL:
        raise argparse.ArgumentTypeError(f"expected an integer of at most {MAX_PARALLEL}, got {value}")
    return value


#: The largest ``--sigma-deg`` that ``synth`` and ``perturb`` take: their tilts are small perturbations of a
#: road camera (MonoEF uses 1 degree); three sigmas of 20 degrees already turn the view by 60.
MAX_SIGMA_DEG = 20.0


OPTION_GROUPS = "option_groups"  # the namespace attribute that remember_options fills


def remember_options(parser: argparse.ArgumentParser, name: str, actions) -> None:
    """Record ``actions`` (what ``add_argument`` returned) as the option group ``name`` of ``parser``'s namespace.

    :func:`changed_options` then compares each with its own default, so no default is written twice. Kept as
    plain ``(flag, dest, default)`` tuples: the namespace goes to worker processes, and actions do not pickle.
    """
    groups = dict(parser.get_default(OPTION_GROUPS) or {})
    groups[name] = tuple((a.option_strings[-1], a.dest, a.default) for a in actions)
    parser.set_defaults(**{OPTION_GROUPS: groups})
    for a in actions:  # each also notes that it was given, for a value equal to its default too
        a.__class__ = _noting_given(type(a))


#: The namespace attribute that holds the ``dest`` of every remembered option given on the command line.
GIVEN_OPTIONS = "_given_options"


@functools.cache
def _noting_given(action_class: type) -> type:
    """``action_class`` that also adds its ``dest`` to the namespace's :data:`GIVEN_OPTIONS`."""

    class Noted(action_class):
        def __call__(self, parser, namespace, values, option_string=None):
            super().__call__(parser, namespace, values, option_string)
            setattr(namespace, GIVEN_OPTIONS, frozenset(getattr(namespace, GIVEN_OPTIONS, ())) | {self.dest})

    Noted.__name__ = f"Noted{action_class.__name__}"
    return Noted


def changed_options(args: argparse.Namespace, name: str) -> list[str]:
    """The options of group ``name`` (:func:`remember_options`) that were given or differ from their defaults.

    Given counts too: ``--roll-prior-std-deg 1`` (its default) without its prior, or ``--seed 0`` with
    ``--method learned``, were taken without a word where any other value was refused.
    """
    options = getattr(args, OPTION_GROUPS, {}).get(name, ())
    given = getattr(args, GIVEN_OPTIONS, frozenset())
    return [flag for flag, dest, default in options if dest in given or getattr(args, dest) != default]


def check_sigma_deg(value: float) -> None:
    """Raise InputError unless ``--sigma-deg`` is finite and in ``[0, MAX_SIGMA_DEG]``."""
    if not (math.isfinite(value) and 0 <= value <= MAX_SIGMA_DEG):
        raise InputError(f"--sigma-deg must be in [0, {MAX_SIGMA_DEG:g}] degrees, got {value}")


def _check_parents(path: Path, flag: str) -> None:
    """InputError when the first existing folder above ``path`` is a file or cannot be written (before the work)."""
    import os

    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{path}: {flag} cannot be made: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{path}: {flag} cannot be made: {parent} is not writable")


def require_file(path: str | Path, what: str) -> Path:
    """``path`` as a Path; InputError when it is a folder or no file (a folder read "calib file not found")."""
    path = Path(path)
    if path.is_dir():
        raise InputError(folder_for_file(path, what))
    if not path.is_file():
        raise InputError(f"{path}: {what} not found")
    return path


def check_out_folder(path: str | Path, flag: str = "--out") -> Path:
    """An output folder (``--out``, ``--plots``): InputError when it exists and is not a folder, or cannot be made."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: {flag} must be a folder, and this is a file")
    if not path.exists():
        _check_parents(path, flag)
    else:
        _check_writable(path, flag)
    return path


def _check_writable(folder: Path, flag: str) -> None:
    """InputError when this user cannot make files in the existing ``folder`` (checked before the work).

    (QA, session 37: a read-only output folder failed with a bare "[Errno 13] Permission denied" after the work,
    the outputs written before it left behind.)
    """
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{folder}: {flag}: this user cannot write into that folder")


def refuse_output_in_inputs(path: str | Path, flag: str, files=(), folders=()) -> None:
    """InputError when the output ``path`` is one of the input ``files`` or lies in one of the input ``folders``."""
    path = Path(path)
    for f in files:
        if same_file(path, f):
            raise InputError(f"{path}: {flag} would overwrite the input {f}: give a path elsewhere")
    where = path.resolve()
    for folder in folders:
        folder = Path(folder).resolve()
        if where == folder or folder in where.parents:
            raise InputError(f"{path}: {flag} lies in the input folder {folder}: give a path elsewhere")


#: The folders of a KITTI object root that its readers read.
KITTI_ROOT_FOLDERS = ("image_2", "label_2", "label_level", "calib")


def refuse_output_in_root(path: str | Path, flag: str, root: str | Path, extra: tuple[str, ...] = ()) -> None:
    """InputError when the output folder ``path`` is the input KITTI ``root`` or lies in one of its data folders.

    Those are :data:`KITTI_ROOT_FOLDERS` and ``extra`` (e.g. train's ``--label-dir``).

    (``perturb k1 --out k1/label_2`` wrote a whole root into the labels, and ``train --data s4 --out s4/label_2`` its
    checkpoints; session 35's QA.)
    """
    where, root = Path(path).resolve(), Path(root).resolve()
    if where == root:
        raise InputError(f"{path}: {flag} is the input root {root}: give a folder outside it")
    refuse_output_in_inputs(path, flag, folders=[root / sub for sub in (*KITTI_ROOT_FOLDERS, *extra)])


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether ``a`` and ``b`` are one existing file (by another path or a link too); False if either is missing."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


class UnreadImages:
    """The images of a command's inputs that could not be read: the others are processed, then the command names them.

    ``attitude`` and ``detect`` stopped at the first one, the later images never processed. The loop over the
    images runs inside :meth:`named_in_errors`, :meth:`add` takes each :class:`~geomono.errors.ImageReadError`
    (the loop goes on to the next image), and :meth:`raise_if_any` ends the command after it.
    """

    def __init__(self) -> None:
        self.errors: list[str] = []

    def add(self, exc: Exception) -> None:
        """One image that could not be read (its error)."""
        self.errors.append(str(exc))

    def _said(self) -> str:
        return f"{len(self.errors)} image(s) could not be read ({self.errors[0]})"

    @contextlib.contextmanager
    def named_in_errors(self):
        """A later one-line error of the loop also names the images already found unreadable (it hid them)."""
        from geomono.errors import GeomonoError

        try:
            yield
        except GeomonoError as exc:
            if not self.errors:
                raise
            raise InputError(f"{exc}; before it, {self._said()}") from None

    def raise_if_any(self, what: str, where: str, total: int) -> None:
        """InputError naming them when there are any: the other images of ``total``, their ``what`` ``where``."""
        if self.errors:
            done = total - len(self.errors)
            others = f"the {what} of the other {done} are {where}" if done else f"no {what} were written"
            raise InputError(f"{self._said()}; {others}")


def check_out_file(path: str | Path, flag: str) -> Path:
    """An output file (``--json``): InputError when it is an existing folder. Checked before the work.

    A name ending in ``/`` is a folder's too (``Path`` drops the slash: ``--json out/`` wrote a file ``out``).
    """
    if str(path).endswith(("/", os.sep)):
        raise InputError(f"{path}: {flag} names a file to write, and a name ending in '/' is a folder's")
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: {flag} names a file to write, and this is a folder")
    if not path.exists():
        _check_parents(path, flag)
    return path


def check_positive(name: str, value: float, allow_zero: bool = True) -> None:
    """Raise InputError for a negative (or zero) numeric flag."""
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        raise InputError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value}")


ATTITUDE_METHODS = ("none", "classical", "learned", "gt")


def learned_estimator(flag: str, weights: str | Path | None = None):
    """The learned attitude regressor (``detector.attitude_net``; torch is imported here, lazily).

    Returns a ``LearnedAttitudeEstimator`` (``.estimate(image_bgr, intr) -> Attitude``) with the shipped
    weights, or ``weights``.

    Raises
    ------
    InputError
        The ``detector`` package cannot be imported; the message names ``flag`` (``--method learned``).
    DetectorError
        The weights are missing or unreadable.
    """
    try:
        from detector.attitude_net import load_default_estimator
    except ImportError as exc:
        raise InputError(f"{flag} needs the learned attitude regressor ({exc})") from None
    return load_default_estimator(weights)


def attitude_source(method: str, roots: list[Path] | None = None, config=None, frame_roots: dict | None = None):
    """Per-frame attitude for ``--attitude none|classical|learned|gt``: ``(frame, image, intr) -> Attitude | None``.

    ``classical`` runs :func:`geomono.attitude.estimate_attitude` with ``config`` (an ``AttitudeConfig``;
    None: the default, accurate path); ``gt`` reads ``attitude.csv`` of each KITTI root in ``roots`` (what
    ``synth`` and ``perturb`` write), each frame in its own root's (``frame_roots``: ``{frame: root}``; several
    roots' files merged by frame name let one root's rows stand for another's frames); ``learned`` loads the
    shipped regressor of ``detector.attitude_net`` (torch, imported here, lazily).

    Raises
    ------
    InputError
        ``gt`` without an ``attitude.csv``, a frame missing from it, or ``learned`` without its weights.
    """
    from geomono.attitude import Attitude

    if method == "none":
        return lambda frame, image, intr: None
    if method == "classical":
        from geomono.attitude import estimate_attitude

        return lambda frame, image, intr: estimate_attitude(image, intr, config)
    if method == "learned":
        estimator = learned_estimator("--attitude learned")
        return lambda frame, image, intr: estimator.estimate(image, intr)
    if method == "gt":
        from geomono.kitti import read_attitude_csv

        per_root: dict[Path, dict[str, tuple[float, float]]] = {}
        for root in roots or []:
            csv_path = Path(root) / "attitude.csv"
            if not csv_path.is_file():
                raise InputError(f"--attitude gt: {csv_path} not found (it comes from geomono synth or perturb)")
            rows = read_attitude_csv(csv_path)
            if not rows:
                raise InputError(f"--attitude gt: {csv_path} has a header but no rows")
            per_root[Path(root)] = rows
        if frame_roots is None:  # every root's rows by frame name
            table = {f: angles for rows in per_root.values() for f, angles in rows.items()}
        else:
            table = {f: per_root[Path(r)][f] for f, r in frame_roots.items() if f in per_root.get(Path(r), {})}
        if not per_root:
            raise InputError("--attitude gt needs KITTI roots with attitude.csv as INPUT")

        def gt(frame, image, intr):
            if frame not in table:
                raise InputError(f"--attitude gt: frame {frame} is not in attitude.csv")
            pitch, roll = table[frame]
            return Attitude(pitch_rad=pitch, roll_rad=roll, valid=True, reason=None)

        gt.frames = frozenset(table)  # the frames it knows, for a check before any work
        return gt
    raise InputError(f"--attitude must be one of {', '.join(ATTITUDE_METHODS)}, got {method!r}")
