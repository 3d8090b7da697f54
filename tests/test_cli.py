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


def test_a_missing_input_folder_makes_nothing_and_draws_nothing(tmp_path, capsys):
    """Issue 41, item 6: ``batch nonexist --out x`` drew a progress bar and made x/batch.log."""
    out = tmp_path / "x"
    assert main(["batch", str(tmp_path / "nonexist"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"mocaplab batch: {tmp_path / 'nonexist'}: input folder does not exist or is " \
                  f"not a folder\n"
    assert not out.exists()


def test_quiet_says_each_failure_and_the_results_name_what_was_written(tmp_path, capsys):
    """Issue 41, item 6: ``--quiet`` showed no failure's reason anywhere but the failures sheet,
    and the results block named files the batch had not written (and not kinetics.csv or
    reports/, which it had)."""
    from mocaplab.processing.formats.books import write_subject_workbook
    from mocaplab.processing.synthetic import make_subject

    src = tmp_path / "in"
    src.mkdir()
    write_subject_workbook(src / "S01.xlsx", make_subject("S01", seed=1, duration_s=1.0,
                                                          activities=("squat",)).record)
    (src / "S02.xlsx").write_bytes(b"PK not a workbook")
    out = tmp_path / "out"
    assert main(["batch", str(src), "--out", str(out), "--quiet", "--no-plots",
                 "--jobs", "1"]) == 1
    said = capsys.readouterr()
    assert said.err.splitlines() == [
        f"mocaplab batch: failed: S02: {src / 'S02.xlsx'}: not a readable Excel workbook "
        f"(invalid Zip archive: Could not find EOCD)"]
    listed = said.out.splitlines()
    assert listed[0] == f"results: {out.resolve()}"
    named = {line.split(": ", 1)[1] for line in listed[1:]}
    assert named == {f"1 workbook(s) <subject>_kinematics.xlsx in {out.resolve()}",
                     *(str(out.resolve() / n) for n in ("population.xlsx", "results.csv",
                                                        "batch.log"))}
    assert all((out / n).exists() for n in ("population.xlsx", "results.csv", "batch.log"))
