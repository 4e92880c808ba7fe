"""Rendering of UAVNav-v0 with numpy only: ``rgb_array`` frames and ``ansi`` text.

Pictures draw ``y = A-1`` at the top (docs/environment.md, "Grid and coordinates"). The
publication figure with a colour bar and legend is :func:`uavnav.experiments.plots.plot_map`;
this module stays dependency-free for the env, and draws what it is given: the env passes its
state (:meth:`uavnav.env.uavnav_env.UAVNavEnv.render`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from uavnav.env.grid import Cell

# colours (RGB)
LOW_SIGNAL = np.array([26, 35, 86], dtype=np.float64)  # weak link: dark blue
HIGH_SIGNAL = np.array([253, 231, 37], dtype=np.float64)  # strong link: yellow
FIXED = np.array([40, 40, 40], dtype=np.uint8)
RANDOM = np.array([214, 39, 40], dtype=np.uint8)
START = np.array([44, 160, 44], dtype=np.uint8)
GOAL = np.array([255, 127, 14], dtype=np.uint8)
PATH = np.array([255, 255, 255], dtype=np.uint8)
UAV = np.array([23, 190, 207], dtype=np.uint8)
GRID_LINE = np.array([90, 90, 110], dtype=np.uint8)


def _cell_box(cell: tuple[int, int], a: int, px: int) -> tuple[slice, slice]:
    """Pixel rows and columns of a cell (row 0 at the top, which is y = A-1)."""
    x, y = cell
    row = a - 1 - y
    return slice(row * px, (row + 1) * px), slice(x * px, (x + 1) * px)


def _centre(cell: tuple[int, int], a: int, px: int) -> tuple[int, int]:
    x, y = cell
    return (a - 1 - y) * px + px // 2, x * px + px // 2


def rgb_array(
    a: int,
    fixed: Iterable[Cell],
    random: Iterable[Cell],
    start: Cell,
    goal: Cell,
    path: Sequence[Cell] = (),
    signal: np.ndarray | None = None,
    px: int = 16,
) -> np.ndarray:
    """``[A*px, A*px, 3]`` uint8: the signal heat map (``signal[x, y]``, dark where None),
    obstacles, start, goal, the trajectory ``path`` and the UAV at its last cell; ``px`` pixels
    per cell."""
    sigma = signal if signal is not None else np.zeros((a, a))
    # the heat map, one colour per cell: [x, y] -> picture rows (top = y = A-1), columns x
    t = np.clip(sigma, 0.0, 1.0).T[::-1, :, None]
    cells = (LOW_SIGNAL + t * (HIGH_SIGNAL - LOW_SIGNAL)).astype(np.uint8)
    frame = np.repeat(np.repeat(cells, px, axis=0), px, axis=1)
    if px >= 6:
        frame[::px, :] = GRID_LINE
        frame[:, ::px] = GRID_LINE
    inset = max(px // 8, 1) if px >= 4 else 0

    def fill(cell, colour, margin=0):
        rows, cols = _cell_box(cell, a, px)
        frame[
            rows.start + margin : rows.stop - margin, cols.start + margin : cols.stop - margin
        ] = colour

    for c in fixed:
        fill(c, FIXED, inset)
    for c in random:
        fill(c, RANDOM, inset)
    fill(start, START, inset)
    fill(goal, GOAL, inset)

    half = max(px // 10, 1)
    for p, q in zip(path[:-1], path[1:], strict=False):
        (r0, c0), (r1, c1) = _centre(p, a, px), _centre(q, a, px)
        frame[
            min(r0, r1) - half : max(r0, r1) + half + 1, min(c0, c1) - half : max(c0, c1) + half + 1
        ] = PATH
    if path:
        r, c = _centre(path[-1], a, px)
        rad = max(px // 4, 1)
        frame[r - rad : r + rad + 1, c - rad : c + rad + 1] = UAV
    return frame


def ascii_map(a: int, fixed, random, start, goal, uav=None, path=()) -> str:
    """The text map of docs/environment.md, "The fixed layout": ``#`` fixed, ``o`` random,
    ``S`` start, ``G`` goal, ``*`` trajectory, ``U`` the UAV (``X`` if it sits on an obstacle);
    y labels at the right."""
    chars = [["."] * a for _ in range(a)]  # chars[y][x]
    for x, y in path:
        chars[y][x] = "*"
    for x, y in fixed:
        chars[y][x] = "#"
    for x, y in random:
        chars[y][x] = "o"
    chars[start[1]][start[0]] = "S"
    chars[goal[1]][goal[0]] = "G"
    if uav is not None:
        x, y = uav
        chars[y][x] = "X" if chars[y][x] in "#o" else "U"
    width = len(str(a - 1))
    return "\n".join("".join(chars[y]) + f" {y:>{width}}" for y in range(a - 1, -1, -1)) + "\n"
