"""uavnav plot on a run folder written by uavnav train: learning curves into RUN/figures/."""

from conftest import fake_run
from uavnav.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def test_a_run_folder_gets_its_learning_curves(tmp_path, capsys):
    run = fake_run(tmp_path, "dqn", 0, learned_from=10)
    assert main(["plot", str(run)]) == 0
    figure = run / "figures" / "learning_curves.png"
    assert f"learning curves: {figure}" in capsys.readouterr().out
    assert figure.read_bytes()[:8] == PNG


def test_a_folder_of_seed_runs_gets_one_line_per_seed(tmp_path, capsys):
    for seed in (0, 1):
        fake_run(tmp_path, "noisy_dqn", seed, learned_from=30)
    folder = tmp_path / "runs" / "noisy_dqn"
    assert main(["plot", str(folder)]) == 0
    assert (folder / "figures" / "learning_curves.png").read_bytes()[:8] == PNG


def test_anything_else_is_one_line(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "not a reproduction folder" in err and "a run folder" in err
    assert len(err.strip().splitlines()) == 1
