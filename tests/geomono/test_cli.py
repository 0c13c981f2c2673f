from geomono.cli import main


def test_help_lists_commands(cli):
    res = cli("--help")
    assert res.returncode == 0 and "geomono" in res.stdout


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 1
    assert "usage" in capsys.readouterr().out


def test_usage_errors_are_one_line_and_exit_1(cli):
    for args in (("eval", "--gt", "x"), ("nosuch",), ("run", "x", "--out", "y", "--stride", "abc")):
        res = cli(*args)
        assert res.returncode == 1, args
        assert len(res.stderr.strip().splitlines()) == 1 and "error" in res.stderr
