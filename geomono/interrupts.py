"""How a command was stopped, and the exit code that says so.

Ctrl-C (SIGINT) and SIGTERM (``kill``, ``timeout``, a service manager) both stop a command as a
KeyboardInterrupt, so that it closes its outputs whole; the exit code then tells them apart as a shell
does for a process the signal killed: 128 + the signal's number, 130 for Ctrl-C and 143 for SIGTERM.
The handlers that turn a signal into the interrupt record it here (:func:`stop`, or :func:`note` for a
handler that raises later); an interrupt no handler recorded (Python's own Ctrl-C) counts as SIGINT.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator

_stopped_by: int | None = None
_first_at: float | None = None  # time.monotonic() of the first signal stop_once raised for

#: A second signal this soon after the first is a double press (:func:`stop_once`), seconds.
DOUBLE_PRESS_S = 1.0


def note(signum: int) -> None:
    """Record ``signum`` as the signal that stops the command (the first one recorded stands)."""
    global _stopped_by
    if _stopped_by is None:
        _stopped_by = int(signum)


def stop(signum: int, frame=None) -> None:
    """A signal handler: record ``signum`` and raise KeyboardInterrupt."""
    note(signum)
    raise KeyboardInterrupt


def stop_once(signum: int, frame=None) -> None:
    """A signal handler as :func:`stop`, but a signal within :data:`DOUBLE_PRESS_S` of the first is only recorded.

    A double Ctrl-C cut ``geomono run``'s closing short (no summary.json, no plot; a crash-safety audit, session
    34). A later one raises again, so a closing that hangs can still be stopped.
    """
    global _first_at
    now = time.monotonic()
    if _first_at is not None and now - _first_at < DOUBLE_PRESS_S:
        note(signum)
        return
    _first_at = now
    stop(signum, frame)


def exit_code() -> int:
    """128 + the recorded signal: 143 after SIGTERM, 130 after Ctrl-C or when none was recorded."""
    return 128 + (signal.SIGINT if _stopped_by is None else _stopped_by)


def reset() -> None:
    """Forget the recorded signal (a command's start: ``geomono.cli.main`` may run several in one process)."""
    global _stopped_by, _first_at
    _stopped_by = _first_at = None


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM back while the block runs; one that came meanwhile stops the command after it.

    For ``import torch``: a Ctrl-C in the middle of it aborted the process from inside a C++ extension
    (``terminate called after throwing ... KeyboardInterrupt``, exit 134) or left torch half-initialised (a
    RuntimeError traceback). The block runs under handlers that only record a signal (Python runs handlers in
    the main thread, whichever thread the signal reached; a blocked signal mask in the main thread alone did
    not hold it back); the first one is raised again once the command's own handlers are back. Outside the main
    thread the block just runs.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    before = {s: signal.signal(s, lambda signum, frame: came.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
    if came:
        signal.raise_signal(came[0])  # to the command's own handler now (interrupts.stop: KeyboardInterrupt)
