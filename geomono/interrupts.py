"""How a command was stopped, and the exit code that says so.

Ctrl-C (SIGINT) and SIGTERM (``kill``, ``timeout``, a service manager) both stop a command as a
KeyboardInterrupt, so that it closes its outputs whole; the exit code then tells them apart as a shell
does for a process the signal killed: 128 + the signal's number, 130 for Ctrl-C and 143 for SIGTERM.
The handlers that turn a signal into the interrupt record it here (:func:`stop`, or :func:`note` for a
handler that raises later); an interrupt no handler recorded (Python's own Ctrl-C) counts as SIGINT.
"""

from __future__ import annotations

import signal

_stopped_by: int | None = None


def note(signum: int) -> None:
    """Record ``signum`` as the signal that stops the command (the first one recorded stands)."""
    global _stopped_by
    if _stopped_by is None:
        _stopped_by = int(signum)


def stop(signum: int, frame=None) -> None:
    """A signal handler: record ``signum`` and raise KeyboardInterrupt."""
    note(signum)
    raise KeyboardInterrupt


def exit_code() -> int:
    """128 + the recorded signal: 143 after SIGTERM, 130 after Ctrl-C or when none was recorded."""
    return 128 + (signal.SIGINT if _stopped_by is None else _stopped_by)


def reset() -> None:
    """Forget the recorded signal (a command's start: ``geomono.cli.main`` may run several in one process)."""
    global _stopped_by
    _stopped_by = None
