"""The mocaplab dispatcher: subcommands found through entry points, clean usage errors."""

from mocaplab.__main__ import main


def test_version_and_help(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("mocaplab ")
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "batch" in out and "sample" in out


def test_unknown_command_and_no_command(capsys):
    assert main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err
    assert main([]) == 2


def test_subcommand_help(capsys):
    assert main(["batch", "--help"]) == 0
    assert "--jobs" in capsys.readouterr().out
