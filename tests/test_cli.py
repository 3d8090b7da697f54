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


def test_no_rust_backtrace_reaches_a_user(monkeypatch, capsys):
    """The environment here sets RUST_BACKTRACE=1; a mocaplab command turns it off for itself
    and every process it starts, so a failure in the reader's Rust code prints no backtrace."""
    import os

    from mocaplab.__main__ import main

    monkeypatch.setenv("RUST_BACKTRACE", "1")
    assert main(["--version"]) == 0
    assert os.environ["RUST_BACKTRACE"] == "0"
