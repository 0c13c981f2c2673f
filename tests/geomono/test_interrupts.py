"""geomono.interrupts: the signal that stopped a command, and its exit code."""

import signal
import time

import pytest

from geomono import interrupts
from geomono.cli import main


@pytest.fixture(autouse=True)
def _forget():
    interrupts.reset()
    yield
    interrupts.reset()


def test_the_exit_code_is_128_plus_the_first_signal_recorded():
    assert interrupts.exit_code() == 130  # an interrupt no handler saw: Python's own Ctrl-C
    interrupts.note(signal.SIGTERM)
    interrupts.note(signal.SIGINT)  # a second signal while the outputs close does not change it
    assert interrupts.exit_code() == 143
    interrupts.reset()
    with pytest.raises(KeyboardInterrupt):
        interrupts.stop(signal.SIGINT)
    assert interrupts.exit_code() == 130


def test_main_exits_143_after_sigterm_and_forgets_it_for_the_next_command(monkeypatch, capsys):
    from geomono.cli import eval as eval_cli

    def terminated(args):
        interrupts.stop(signal.SIGTERM)

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(eval_cli, "run", terminated)
    assert main(["eval", "--gt", "x", "--det", "y"]) == 143
    monkeypatch.setattr(eval_cli, "run", interrupted)
    assert main(["eval", "--gt", "x", "--det", "y"]) == 130  # the SIGTERM of the command before is forgotten
    assert capsys.readouterr().err.count("geomono eval: interrupted") == 2


def test_a_second_signal_within_a_double_press_only_is_recorded_and_a_later_one_stops_again(monkeypatch):
    # a crash-safety audit (session 34): a second Ctrl-C within ~10 ms of the first cut geomono run's closing
    # short (no summary.json); now it is taken as the same press, and a signal after DOUBLE_PRESS_S stops again
    now = [100.0]
    monkeypatch.setattr(interrupts.time, "monotonic", lambda: now[0])
    with pytest.raises(KeyboardInterrupt):
        interrupts.stop_once(signal.SIGINT)
    now[0] += 0.01
    interrupts.stop_once(signal.SIGTERM)  # recorded, not raised: the first signal's code stands
    assert interrupts.exit_code() == 130
    now[0] += interrupts.DOUBLE_PRESS_S
    with pytest.raises(KeyboardInterrupt):
        interrupts.stop_once(signal.SIGINT)  # a closing that hangs can still be stopped


def test_run_takes_ctrl_c_through_the_double_press_handler_and_gives_the_handler_back(monkeypatch, tmp_path):
    import geomono.cli.run as run_cli

    seen = []

    def one(video, out, camera, args, progress):
        seen.append(signal.getsignal(signal.SIGINT))
        return {"video": str(video), "out": str(out), "interrupted": False}

    monkeypatch.setattr(run_cli, "_run_one", one)
    monkeypatch.setattr(run_cli, "_line", lambda r: "ok")
    before = signal.getsignal(signal.SIGINT)
    (tmp_path / "frames").mkdir()
    assert main(["run", str(tmp_path / "frames"), "--out", str(tmp_path / "out"), "--fov-deg", "60"]) == 0
    assert seen == [interrupts.stop_once] and signal.getsignal(signal.SIGINT) is before


def test_a_signal_in_a_deferred_block_stops_the_command_after_it():
    # QA (session 36): a Ctrl-C inside `import torch` aborted the process from a C++ extension (exit 134);
    # detector's import of torch now holds the signal back until the import is done (also with other threads
    # about, which a signal mask in the main thread alone did not hold it from)
    import os
    import threading

    worker = threading.Thread(target=time.sleep, args=(0.5,))
    worker.start()
    finished = []
    previous = signal.signal(signal.SIGINT, interrupts.stop)
    interrupts.reset()
    try:
        with pytest.raises(KeyboardInterrupt):
            with interrupts.deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # (time for a signal that was not held back to interrupt the block)
                finished.append(True)
        assert finished == [True] and interrupts.exit_code() == 130
        assert signal.getsignal(signal.SIGINT) is interrupts.stop  # the command's handler is back
    finally:
        signal.signal(signal.SIGINT, previous)
        interrupts.reset()
        worker.join()
