"""uavnav enjoy: one greedy episode on a held-out map as text frames or an animated GIF
(uavnav.cli.enjoy)."""

import numpy as np
import pytest
from PIL import Image

import uavnav
from uavnav.cli import main
from uavnav.cli.enjoy import play, with_step_bar, write_gif
from uavnav.env.config import EnvConfig
from uavnav.training.evaluate import held_out_maps


def first_map(seed=10_000):
    return held_out_maps(EnvConfig(), 1, seed).random_obstacles[0]


def test_the_gif_has_a_frame_per_state_and_is_a_gif(trained_run, tmp_path, capsys):
    run, gif = trained_run("dqn"), tmp_path / "episode.gif"
    assert main(["enjoy", str(run), "--gif", str(gif), "--fps", "5"]) == 0
    episode = play(uavnav.load_policy(run), EnvConfig(), first_map(), "rgb_array")
    assert gif.read_bytes()[:6] == b"GIF89a"
    with Image.open(gif) as image:
        assert image.n_frames == episode.steps + 1
        assert image.info["loop"] == 0 and image.info["duration"] == 200
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-1] == episode.outcome
    assert f"{episode.steps + 1} frames (the start and {episode.steps} steps)" in lines[-2]


def test_the_text_frames_end_with_the_outcome(trained_run, capsys):
    run = trained_run("dqn")
    assert main(["enjoy", str(run), "--seed", "3"]) == 0
    out = capsys.readouterr().out
    episode = play(uavnav.load_policy(run), EnvConfig(), first_map(3), "ansi")
    lines = out.strip().splitlines()
    assert lines[-1] == episode.outcome and lines[-1].startswith("outcome: ")
    heads = [line for line in lines if line.startswith("step ")]
    assert len(heads) == episode.steps + 1 and heads[0] == f"step 0/{episode.steps}: start"
    assert episode.frames[-1] in out and "\x1b[" not in out  # not a terminal: no screen clears


@pytest.mark.parametrize(
    ("policy", "ending"),
    [(lambda obs: 4, "timed out after 40 steps at (0, 0)"), (lambda obs: 3, "timed out")],
)
def test_a_policy_that_stays_put_still_gets_a_frame_per_step(policy, ending, tmp_path):
    """Hovering (or flying off the grid) renders equal frames, which GIF writers merge."""
    episode = play(policy, EnvConfig(), first_map(), "rgb_array")
    assert episode.steps == 40 and ending in episode.outcome
    assert all(np.array_equal(f, episode.frames[1]) for f in episode.frames[1:])
    frames = with_step_bar(episode.frames, 40)
    assert len({f.tobytes() for f in frames}) == 41
    with Image.open(write_gif(frames, tmp_path / "hover.gif", 4)) as image:
        assert image.n_frames == 41


def test_a_short_frame_is_scaled_so_every_step_shows(tmp_path):
    frames = [np.zeros((10, 10, 3), dtype=np.uint8)] * 41
    bars = with_step_bar(frames, 40)
    assert bars[0].shape[1] == 40 and len({f.tobytes() for f in bars}) == 41


def test_bad_fps_is_one_line(trained_run, capsys):
    assert main(["enjoy", str(trained_run("dqn")), "--fps", "0"]) == 2
    assert "--fps: must be positive" in capsys.readouterr().err


def test_in_a_terminal_the_frames_replace_each_other_at_fps(monkeypatch):
    import io

    from uavnav.cli import enjoy

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    sleeps = []
    monkeypatch.setattr(enjoy.time, "sleep", sleeps.append)
    episode = play(lambda obs: 4, EnvConfig(), first_map(), "ansi")
    out = Terminal()
    enjoy.print_frames(episode, 8, out)
    assert sleeps == [0.125] * 40 and out.getvalue().count("\x1b[H\x1b[2J") == 41
    assert out.getvalue().rstrip().endswith(episode.outcome)
