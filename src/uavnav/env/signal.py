"""Signal model (docs/environment.md, "Signal model"): Eq. 3 of the paper with normalised
coordinates and the obstacle attenuation its text describes.

``sigma(p) = exp(-beta * ||(p - b) / (A-1)||^2) * kappa ** m(p)``, where ``m(p)`` counts the
obstacle cells ``o`` with ``||p - o||^2 < D_min`` (for D_min = 2.5: the cell itself and its 8
neighbours). Deviation 2: the paper gives no attenuation formula, and with raw cell units
``exp(-2.5 d^2)`` vanishes one cell from the base station.
"""

from __future__ import annotations

import math

import numpy as np

from uavnav.env.grid import Cell


def near_offsets(d_min: float) -> list[tuple[int, int, float]]:
    """Offsets ``(dx, dy, dx^2 + dy^2)`` with squared length below ``d_min``."""
    r = math.ceil(math.sqrt(d_min))
    return [
        (dx, dy, float(dx * dx + dy * dy))
        for dx in range(-r, r + 1)
        for dy in range(-r, r + 1)
        if dx * dx + dy * dy < d_min
    ]


def near_obstacle_sums(occ: np.ndarray, d_min: float) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: ``m(p)``, the number of obstacles with ``||p - o||^2 < d_min``, and
    ``sum_o min(0, ||p - o||^2 - d_min) / d_min`` (the C4 hinge of phi6).

    ``occ`` is ``[..., A, A]`` bool; both results are float64 of the same shape. Only obstacles
    closer than ``sqrt(d_min)`` contribute to either, so a sum over the few offsets inside that
    radius is exact.
    """
    occ = np.asarray(occ, dtype=bool)
    a = occ.shape[-1]
    r = math.ceil(math.sqrt(d_min))
    padded = np.zeros((*occ.shape[:-2], a + 2 * r, a + 2 * r), dtype=np.float64)
    padded[..., r : r + a, r : r + a] = occ  # zero-padded by r (np.pad's result, cheaper)
    count = np.zeros(occ.shape, dtype=np.float64)
    hinge = np.zeros(occ.shape, dtype=np.float64)
    for dx, dy, d2 in near_offsets(d_min):
        # obstacle at p + (dx, dy), seen from every cell p at once
        shifted = padded[..., r + dx : r + dx + a, r + dy : r + dy + a]
        count += shifted
        hinge += shifted * ((d2 - d_min) / d_min)
    return count, hinge


def path_loss(grid_size: int, base_station: Cell, beta: float) -> np.ndarray:
    """``exp(-beta * ||(p - b) / (A-1)||^2)`` on the ``[A, A]`` grid (obstacle-free signal)."""
    x = np.arange(grid_size, dtype=np.float64)
    dx = ((x - base_station[0]) / (grid_size - 1))[:, None]
    dy = ((x - base_station[1]) / (grid_size - 1))[None, :]
    return np.exp(-beta * (dx * dx + dy * dy))
