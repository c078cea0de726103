"""The command line of CONTRACTS.md: every command is there, has --help, and bad input is one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from uav_camera_array import cli

CONTRACT_COMMANDS = (
    "demo",
    "simulate",
    "replay",
    "triangulate",
    "detect",
    "uplink",
    "evaluate",
    "calibrate",
)
CALIBRATE_STEPS = ("check", "intrinsics", "extrinsics", "selfcal")


def test_every_contract_command_is_registered():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(CONTRACT_COMMANDS) <= set(sub.choices)
    cal = next(a for a in sub.choices["calibrate"]._actions if a.dest == "calibrate_command")
    assert set(CALIBRATE_STEPS) <= set(cal.choices)


@pytest.mark.parametrize(
    "argv", [[c] for c in CONTRACT_COMMANDS] + [["calibrate", s] for s in CALIBRATE_STEPS]
)
def test_every_command_has_help(argv, capsys):
    with pytest.raises(SystemExit) as done:
        cli.main([*argv, "--help"])
    assert done.value.code == 0
    assert "usage: uav-camera-array" in capsys.readouterr().out


def test_no_command_prints_help_and_fails(capsys):
    assert cli.main([]) == 2
    assert "COMMAND" in capsys.readouterr().err


def test_bad_input_is_one_line_naming_the_file_and_exit_2(tmp_path):
    missing = tmp_path / "nowhere.csv"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "uav_camera_array.cli",
            "triangulate",
            str(missing),
            "--calib",
            str(tmp_path),
            "-o",
            str(tmp_path / "t.csv"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert (
        len(lines) == 1
        and lines[0].startswith("uav-camera-array: ")
        and "Traceback" not in run.stderr
    )


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["triangulate"], "the following arguments are required"),
        (["replay", "bag", "--workers", "abc"], "--workers: invalid int value"),
        (["bogus"], "invalid choice: 'bogus'"),
    ],
)
def test_usage_errors_are_one_line_too(argv, words, capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(argv)
    assert done.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uav-camera-array") and words in lines[0]
    assert "--help)" in lines[0]


def test_python_dash_m_runs_the_command_line():
    run = subprocess.run(
        [sys.executable, "-m", "uav_camera_array", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0 and run.stdout.startswith("uav-camera-array ")


def test_a_reader_that_leaves_early_is_not_an_error():
    # `uav-camera-array calibrate check calib --json | head -c 10`
    proc = subprocess.Popen(
        [sys.executable, "-m", "uav_camera_array.cli", "calibrate", "check", "calib", "--json"],
        cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before the command prints: its write gets EPIPE
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 0
    assert "Traceback" not in err
