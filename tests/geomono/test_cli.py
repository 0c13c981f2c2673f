from geomono.cli import main


def test_help_lists_commands(cli):
    res = cli("--help")
    assert res.returncode == 0 and "geomono" in res.stdout


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 1
    assert "usage" in capsys.readouterr().out
