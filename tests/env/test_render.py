"""render_mode "rgb_array" and "ansi" (docs/environment.md, "Rendering")."""

import numpy as np
import pytest

from uavnav.env.render import FIXED, GOAL, RANDOM, START, UAV


def test_ansi_shows_the_map_and_the_uav(make_env):
    env = make_env(render_mode="ansi")
    env.reset(seed=0)
    env.step(0)  # up
    text = env.render()
    rows = text.splitlines()
    assert len(rows) == 15 and rows[0].startswith(".......#......G") and rows[0].endswith("14")
    assert rows[-1].startswith("S..#")
    assert rows[-2][0] == "U"  # the UAV at (0, 1), one row above the start
    assert sum(row[:15].count("o") for row in rows) == 6


def test_ansi_marks_a_crash(make_env):
    env = make_env(render_mode="ansi")
    env.reset(
        seed=0, options={"random_obstacles": [[5, 5], [5, 6], [5, 7], [6, 6], [9, 1], [9, 2]]}
    )
    for a in (1, 1, 1):  # right into the wall at x = 3
        env.step(a)
    assert env.render().splitlines()[-1].startswith("S**X")


def test_rgb_array_draws_every_element(make_env):
    env = make_env(render_mode="rgb_array", render_cell_pixels=10)
    env.reset(seed=1)
    for a in (0, 0, 1):
        env.step(a)
    frame = env.render()
    assert frame.shape == (150, 150, 3) and frame.dtype == np.uint8

    def centre(cell):
        x, y = cell
        return frame[(14 - y) * 10 + 5, x * 10 + 5]

    np.testing.assert_array_equal(centre(env.fixed_obstacles[0]), FIXED)
    np.testing.assert_array_equal(centre(env.random_obstacles[0]), RANDOM)
    np.testing.assert_array_equal(centre((14, 14)), GOAL)
    np.testing.assert_array_equal(frame[(14 - 0) * 10 + 1, 0 * 10 + 1], START)
    np.testing.assert_array_equal(centre(env.position), UAV)
    # the heat map: a free cell near the base station is brighter than one far away
    assert centre((1, 1)).sum() > centre((13, 13)).sum()


def test_render_without_mode_returns_none(make_env):
    env = make_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None
