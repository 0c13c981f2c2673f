"""geomono.interrupts: the signal that stopped a command, and its exit code."""

import signal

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
