"""The ``uavnav`` command: map picture and clear errors on bad input."""

import subprocess
import sys

import pytest

from uavnav.cli import main


def test_map_writes_png_and_prints_the_optimum(tmp_path, capsys):
    out = tmp_path / "fig" / "map.png"
    assert main(["map", "--seed", "3", "--out", str(out), "--ascii"]) == 0
    text = capsys.readouterr().out
    assert "shortest path (BFS): 28 steps" in text
    assert "reaches the goal in 28 steps" in text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.parent.glob(".*"))  # no temp file left behind
    ascii_rows = [line for line in text.splitlines() if line[:15].count(".") > 3]
    assert len(ascii_rows) == 15 and sum(r[:15].count("*") for r in ascii_rows) == 27


def test_map_accepts_env_overrides(capsys):
    assert main(["map", "--set", "env.n_random=10", "--set", "env.kappa=0.5"]) == 0
    assert "10 random obstacles" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["map", "--set", "env.kappa=2"], "env.kappa"),
        (["map", "--set", "env.nrandom=3"], "did you mean 'n_random'"),
        (["map", "--set", "kappa"], "expected section.field=value"),
        (["map", "--set", "env.goal=[3, 0]"], "inside a fixed obstacle"),
        (["map", "--set", "env.obs_mode=pixels"], "env.obs_mode"),
        (["map", "--set", "env.reward_weights=[0.5, 0.5]"], "env.reward_weights"),
        (["map", "--gamma", "2"], "gamma"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_console_script_usage_errors_exit_2():
    proc = subprocess.run(
        [sys.executable, "-m", "uavnav.cli", "map", "--seed", "x"], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "invalid int value" in proc.stderr and "Traceback" not in proc.stderr
    help_text = subprocess.run(
        [sys.executable, "-m", "uavnav.cli", "map", "--help"], capture_output=True, text=True
    ).stdout
    for option in ("--seed", "--out", "--ascii", "--gamma", "--set"):
        assert option in help_text


def test_written_files_follow_the_umask(tmp_path):
    import os

    from uavnav.files import atomic_write_text

    old = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


@pytest.mark.parametrize("how", ["script", "python -m"])
def test_version_from_the_script_and_python_m_uavnav(how):
    from pathlib import Path

    from uavnav import __version__

    script = str(Path(sys.executable).with_name("uavnav"))
    argv = [script] if how == "script" else [sys.executable, "-m", "uavnav"]
    out = subprocess.run([*argv, "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == f"uavnav {__version__}"


def test_a_closed_pipe_ends_the_command_quietly():
    """`uavnav ... | head -1`: no "Broken pipe" error, exit 0."""
    code = (
        "import sys, uavnav.cli as c\n"
        "c.cmd_map = lambda args: [print('x' * 100) for _ in range(100_000)] and 0\n"
        "sys.exit(c.main(['map']))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    proc.stdout.readline()
    proc.stdout.close()  # the reader goes away
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0
    assert err == ""
