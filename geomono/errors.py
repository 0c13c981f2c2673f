"""One root error for the project, one subclass per stage.

The CLI turns every :class:`GeomonoError` into one line on stderr and exit code 1. Per-frame
failures (too few segments, no consensus) are *results* that carry a reason, not exceptions.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


class GeomonoError(Exception):
    """Root of every error that geomono raises on purpose (bad input, bad files)."""


class CameraError(GeomonoError):
    """Intrinsics that cannot describe a camera: NaN or non-positive focal length, bad strings."""


class CalibFormatError(GeomonoError):
    """A calibration file that cannot be parsed or lacks the matrix we need."""


class LabelFormatError(GeomonoError):
    """A KITTI label file with a malformed line."""


class ImageReadError(GeomonoError):
    """An image that is missing or cannot be decoded."""


class InputError(GeomonoError):
    """A command-line input that does not exist or is of the wrong kind."""


class VideoError(GeomonoError):
    """A video that cannot be opened or decoded at all."""


class PosesError(GeomonoError):
    """A KITTI odometry poses, times or calib file that cannot be used."""


class EvalError(GeomonoError):
    """Inputs of the KITTI evaluation that cannot be scored."""


class DetectorError(GeomonoError):
    """Weights or checkpoints that cannot be loaded, a model that cannot run."""


class OutputError(GeomonoError):
    """An output that could not be written (a full disk): named, with what it holds."""


def folder_for_file(path, what: str) -> str:
    """The message for a folder given where a file is read: ``"{path}: is a folder, expected a {what}"``."""
    return f"{path}: is a folder, expected {'an' if what[:1] in 'aeiou' else 'a'} {what}"


def read_text(path, what: str, error: type[GeomonoError] = InputError) -> str:
    """The text of a file (UTF-8; a leading byte-order mark dropped); a missing or unreadable one raises ``error``.

    Messages: ``"{path}: {what} not found"``, ``"{path}: is a folder, expected a {what}"`` and ``"{path}: cannot
    read {what} (...)"``. A byte-order mark, as some Windows editors write, would otherwise stick to the first field
    (``'\ufeffCar'``).
    """
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:  # its message was a bare "[Errno 21] Is a directory" in brackets
        raise error(folder_for_file(path, what)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read {what} ({exc})") from None


class _DuplicateKey(Exception):
    pass


def _refuse_duplicate_keys(pairs: list[tuple[str, object]]) -> dict:
    seen = set()
    for k, _ in pairs:
        if k in seen:
            raise _DuplicateKey(json.dumps(k))
        seen.add(k)
    return dict(pairs)


def strict_json(text: str, where, error: type[GeomonoError] = InputError) -> object:
    """``json.loads`` of a file the user gives; what it would read wrong or not at all raises ``error``.

    ``json`` keeps the last of a key given twice without a word (``{"pitch_deg": 1.2, "pitch_deg": -1.2}``
    read -1.2), and arrays nested thousands deep or an integer of 5000 digits raise RecursionError and
    ValueError. Messages: ``"{where}: not valid JSON (line N: ...)"``, ``"{where}: the key "k" is given
    twice"``, ``"{where}: not JSON that can be read (...)"``; a text of one line is placed by its column.
    """
    try:
        return json.loads(text, object_pairs_hook=_refuse_duplicate_keys)
    except json.JSONDecodeError as exc:  # (one line of a JSON-lines file: its column; ``where`` names the line)
        at = f"line {exc.lineno}" if "\n" in text.strip() else f"column {exc.colno}"
        raise error(f"{where}: not valid JSON ({at}: {exc.msg})") from None
    except _DuplicateKey as exc:
        raise error(f"{where}: the key {exc} is given twice") from None
    except (RecursionError, ValueError) as exc:
        raise error(f"{where}: not JSON that can be read ({type(exc).__name__}: {exc})") from None


def first_names(names, shown: int = 5) -> str:
    """The first ``shown`` of ``names`` for a message, comma-separated, and how many more: ``a, b and 3 more``."""
    names = list(names)
    return ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")


@contextmanager
def replaced_whole(path) -> Iterator[Path]:
    """The path to write ``path``'s new content to: a file beside it, renamed over ``path`` when the block ends.

    Whole or not at all: a failure part-way (a full disk, a file-size limit, a kill, an error in the block) leaves
    ``path`` as it was, never cut mid-line, and the temporary file is removed. An OSError that names no file (or
    the temporary one) gets ``path``. A link or anything but a regular file (``/dev/stdout``, ``/dev/null``, a
    pipe) is yielded as itself, written through.
    """
    import os

    path = Path(path)
    if path.is_symlink() or (path.exists() and not path.is_file()):
        yield path
        return
    tmp = path.with_name(f".{path.name}.part")
    try:
        yield tmp
        if path.exists():  # the file it replaces keeps its permissions (a new file took the umask's)
            import shutil

            shutil.copymode(path, tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.filename in (None, str(tmp)):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise


@contextmanager
def whole_frame(files, streams=()) -> Iterator[None]:
    """One frame's files and rows, all of them or none.

    On an error or Ctrl-C in the block, ``files`` are removed and each open text file of ``streams`` (None ones
    skipped) is cut back to where it stood at the start: its rows of the frame go. ``synth`` and ``perturb``
    write a frame's image, calib and labels, then its rows in ``attitude.csv`` (and ``poses.txt`` / ``times.txt``
    or ``perturb.csv``): a Ctrl-C between the two left a frame without its rows.
    """
    streams = [f for f in streams if f is not None]
    ends = [f.tell() for f in streams]
    try:
        yield
    except BaseException:
        for f in files:
            Path(f).unlink(missing_ok=True)
        for f, end in zip(streams, ends):
            f.truncate(end)
        raise


def append_whole_line(f, line: str, path) -> None:
    """Append ``line`` to ``f`` whole or not at all; ``f`` a binary file opened unbuffered (``buffering=0``).

    On an OSError (a full disk) the part of the line already written is cut off again, so the file still ends with
    its last whole line, and the error names ``path``. (``geomono attitude --out`` on a full disk left a torn JSON
    line, which a JSON-lines reader refuses, and said only "[Errno 28] No space left on device".) A pipe or another
    file without a position is written as it comes.
    """
    seekable = f.seekable()  # a pipe (--out /dev/stdout | cat) has no position to go back to: "Illegal seek"
    end = f.tell() if seekable else None
    view = memoryview(line.encode("utf-8"))
    try:
        while view:
            view = view[f.write(view) :]
    except OSError as exc:
        try:
            if seekable:
                f.truncate(end)
                f.seek(end)
        except OSError:  # (nothing more to do: the error below says what failed)
            pass
        raise OSError(exc.errno, exc.strerror, str(path)) from None


def write_file_atomic(path, data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8) whole or not at all (:func:`replaced_whole`).

    A half-written label file made the next ``geomono detect`` into that folder refuse it as "not a label file of
    detections".
    """
    with replaced_whole(path) as target:
        target.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
