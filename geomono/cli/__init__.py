"""The ``geomono`` command line: one thin module per command.

Each command module defines ``add_parser(subparsers)`` (which registers the sub-command and sets
``func``) and does its heavy imports inside the function that runs it. Every
:class:`~geomono.errors.GeomonoError` becomes one line on stderr and exit code 1.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

# In data-flow order; a module that is not there (yet) is simply not offered.
COMMANDS = (
    "attitude",
    "synth",
    "perturb",
    "eval",
    "train",
    "detect",
    "export",
    "run",
    "compare",
    "calibrate",
    "intrinsics",
    "demo",
)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr and exit code 1 (``CONTRACTS.md``)."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(1, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _command_parser(parser: argparse.ArgumentParser, command: str | None) -> argparse.ArgumentParser:
    """The sub-command's parser (the top-level one when there is none)."""
    for action in parser._actions:  # noqa: SLF001 - argparse keeps its sub-parsers only there
        if isinstance(action, argparse._SubParsersAction) and command in action.choices:  # noqa: SLF001
            return action.choices[command]
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available sub-command."""
    parser = _Parser(
        prog="geomono",
        description="Camera pitch and roll from the image; pitch/roll-immune monocular 3D detection.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"geomono.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"geomono.cli.{name}":
                continue
            raise
        module.add_parser(sub)
    return parser


# Options whose value is a comma-separated list of numbers. argparse takes "-700,700,300,200" for an option
# (only single negative numbers look like values to it), so such a value is joined to its flag first. argparse
# also accepts a flag's unambiguous prefix; no other flag of a command starts with "--intr".
_NUMBER_LIST_OPTIONS = ("--intrinsics",)
_MIN_PREFIX = len("--intr")
_NEGATIVE_NUMBER_LIST = re.compile(r"^-[0-9.][0-9.eE+-]*(,[^,]*)+$")


def _join_negative_number_lists(argv: list[str]) -> list[str]:
    """``[..., "--intrinsics", "-7,7,3,2", ...]`` -> ``[..., "--intrinsics=-7,7,3,2", ...]``; nothing after ``--``."""

    def is_list_option(arg: str) -> bool:
        return len(arg) >= _MIN_PREFIX and any(name.startswith(arg) for name in _NUMBER_LIST_OPTIONS)

    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--":  # the rest are positional arguments
            return out + argv[i:]
        if is_list_option(argv[i]) and i + 1 < len(argv) and _NEGATIVE_NUMBER_LIST.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in ``exc``'s chain of causes and contexts."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def _empty_value(command_parser, args: argparse.Namespace) -> str | None:
    """The flag (or argument) given an empty string, None if none was."""
    for action in command_parser._actions:
        value = getattr(args, action.dest, None)
        if value == "" or (isinstance(value, list) and "" in value):
            return action.option_strings[0] if action.option_strings else (action.metavar or action.dest).upper()
    return None


def _open_closed_streams() -> None:
    """Standard output or error closed by the caller (`>&-`, `2>&-`): onto /dev/null, said on stderr if it is open.

    Closed, the first record written to stdout ended in an AttributeError traceback, and with stderr closed a
    warning's EBADF made the error handler fail as well (exit 1, no word).
    """
    import os

    for fd, name in ((2, "stderr"), (1, "stdout")):
        try:
            os.fstat(fd)
            if getattr(sys, name) is not None:
                continue
        except OSError:
            pass
        setattr(sys, name, open(os.devnull, "w"))  # noqa: SIM115 - for the process's life
        if name == "stdout":
            print("geomono: warning: standard output is closed: what it prints is lost", file=sys.stderr)


class _Diagnostics:
    """``sys.stderr`` for a command's run: what cannot be written (a full disk, ``2>/dev/full``) is dropped.

    Warnings and progress bars are words about the work, not the work: a warning that failed to write ended the
    command with exit 1 and no record written (session 35's QA). Everything else is the stream's own.
    """

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except (OSError, ValueError):  # (ValueError: a stream closed under it)
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except (OSError, ValueError):
            pass

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _say(message: str) -> None:
    """Print a command's last word on stderr, on a line of its own.

    The progress bars still drawn are closed first: a bar still referenced when the error reached here (its
    frame kept alive by the traceback) had the message printed after its carriage return, on its line.
    """
    tqdm = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm, "tqdm", None), "_instances", ())):
        try:
            bar.close()
        except Exception:  # noqa: BLE001 - a bar that cannot close must not hide the message
            pass
    print(message, file=sys.stderr)


def _terminate_as_interrupt():
    """Take SIGTERM (``kill``, ``timeout``, a service manager) as Ctrl-C; the handler it replaces, or None.

    Every command closes its outputs whole on Ctrl-C; on SIGTERM perturb died mid-frame, leaving a cut PNG and a
    frame without its rows. (``run`` sets its own handlers; only the main thread can set one.)
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    from geomono import interrupts

    return signal.signal(signal.SIGTERM, interrupts.stop)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``geomono`` console script; returns the exit code."""
    from geomono import interrupts
    from geomono.malloc import keep_freed_memory

    interrupts.reset()
    keep_freed_memory()  # fewer page faults per frame (geomono.malloc)
    _open_closed_streams()
    stderr = sys.stderr
    sys.stderr = _Diagnostics(stderr)
    try:
        return _main(argv)
    finally:
        sys.stderr = stderr


def _main(argv: list[str] | None) -> int:
    """:func:`main`'s work, with stderr's failures dropped."""
    from geomono import interrupts
    from geomono.errors import GeomonoError

    try:
        parser = build_parser()
        words = _join_negative_number_lists(sys.argv[1:] if argv is None else list(argv))
        args, unknown = parser.parse_known_args(words)
        if unknown:  # said by the command's own parser, as its other usage errors are (one before it: the top's)
            command = getattr(args, "command", None)
            after = command in words and words.index(unknown[0]) > words.index(command)
            (_command_parser(parser, command) if after else parser).error(
                f"unrecognized arguments: {' '.join(unknown)}"
            )
    except KeyboardInterrupt:  # a Ctrl-C at the start gave a traceback
        print("geomono: interrupted", file=sys.stderr)
        return 130
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    empty = _empty_value(_command_parser(parser, args.command), args)
    if empty is not None:  # `--calib "$CALIB"` with the variable unset fell back to an assumed camera without a word
        _command_parser(parser, args.command).error(f"{empty}: an empty value (an unset shell variable?)")
    previous = _terminate_as_interrupt() if args.command != "train" else None  # (train handles its own)
    try:
        code = args.func(args)
    except GeomonoError as exc:
        _say(f"geomono {args.command}: error: {exc}")
        return 1
    except KeyboardInterrupt:
        _say(f"geomono {args.command}: interrupted")
        return interrupts.exit_code()
    except ImportError as exc:
        if _caused_by_interrupt(exc):  # a Ctrl-C during an extension's import comes as its ImportError
            _say(f"geomono {args.command}: interrupted")
            return interrupts.exit_code()
        _say(f"geomono {args.command}: error: a package failed to import ({exc}); reinstall geomono")
        return 1
    except BrokenPipeError:  # the reader left (`| head -1`): stop quietly, as a filter does
        # stdout onto /dev/null, so that the interpreter's flush at exit does not fail a second time (exit 120)
        import os

        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):  # no real file under sys.stdout
            pass
        return 0
    except OSError as exc:  # disk full, permission denied...: a user's environment, not a bug
        _say(f"geomono {args.command}: error: {exc}")
        return 1
    except Exception as exc:
        if _caused_by_interrupt(exc):  # an extension's own error for a Ctrl-C inside it (torch: a RuntimeError)
            _say(f"geomono {args.command}: interrupted")
            return interrupts.exit_code()
        raise
    finally:
        if previous is not None:  # (main called in a process of its own: its handler back)
            import signal

            signal.signal(signal.SIGTERM, previous)
    return int(code or 0)
