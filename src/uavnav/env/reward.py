"""The seven reward terms (Eq. 1, normalised) and the step reward (Eq. 2); docs/environment.md,
"Reward".

Pure array functions: they take positions and per-cell quantities of any shape, so the
single env, the vector env and the oracle compute rewards with the same code.

With ``p = p_n``, ``q = p_{n-1}``, goal ``g``, ``Delta = ||p - q||^2``, ``L = 2(A-1)``:

======  ============================================  ==============================
term    definition                                    paper term
======  ============================================  ==============================
phi1    ``-||p - g||^2 / (2 (A-1)^2)``                 ``-nu1 D_n``
phi2    ``Delta``                                      ``nu2 ||p_n - p_{n-1}||^2``
phi3    ``(T_max - Delta) / T_max``                    ``nu3 (T_max - ||.||^2)``
phi4    ``(x + y) / L``                                ``nu4 (x_n, y_n)``
phi5    ``((A-1-x) + (A-1-y)) / L``                    ``nu5 ((A-1,A-1) - (x_n,y_n))``
phi6    ``sum_i min(0, ||p - o_i||^2 - D_min) / D_min``  ``nu6 sum_i (||p - o_i||^2 - D_min)``
phi7    ``sigma(p) - sigma_min``                       ``nu7 (sigma_n - sigma_min)``
======  ============================================  ==============================
"""

from __future__ import annotations

import numpy as np

from uavnav.env.config import EnvConfig

N_TERMS = 7


def reward_terms(x, y, moved, hinge, sigma, config: EnvConfig) -> np.ndarray:
    """phi1..phi7 at position ``(x, y)``, stacked on a new last axis (float64).

    ``moved`` is Delta (1 if the UAV changed cell, else 0), ``hinge`` the per-cell C4 sum of
    phi6 and ``sigma`` the signal at ``(x, y)``; all broadcast together.
    """
    a1 = config.grid_size - 1
    gx, gy = config.goal
    big_l = config.path_bound
    t_max = config.max_steps
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    delta = np.asarray(moved, dtype=np.float64)
    phi = (
        -((x - gx) ** 2 + (y - gy) ** 2) / (2.0 * a1 * a1),
        delta,
        (t_max - delta) / t_max,
        (x + y) / big_l,
        ((a1 - x) + (a1 - y)) / big_l,
        np.asarray(hinge, dtype=np.float64),
        np.asarray(sigma, dtype=np.float64) - config.sigma_min,
    )
    return np.stack(np.broadcast_arrays(*phi), axis=-1)


def weighted_sum(terms: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``sum_i nu_i phi_i`` over the last axis of ``terms``, added left to right (the order of
    ``np.sum`` over a short last axis, spelled out: a sum over the first terms, precomputed,
    continues to the same bits by adding the rest in turn)."""
    r = terms[..., 0] * weights[0]
    for i in range(1, terms.shape[-1]):
        r = r + terms[..., i] * weights[i]
    return r


def manhattan_to_goal(x, y, config: EnvConfig):
    """d(p): Manhattan distance to the goal, the potential of the progress shaping."""
    gx, gy = config.goal
    return np.abs(np.asarray(x) - gx) + np.abs(np.asarray(y) - gy)


def step_reward(
    terms: np.ndarray, reached_goal, collided, d_prev, d_new, config: EnvConfig
) -> np.ndarray:
    """R_n of Eq. 2 plus the optional shaping, from the seven terms (last axis of ``terms``).

    ``R = sum_i nu_i phi_i``; ``R + r_goal`` on reaching the goal; ``-|R| + r_collision`` on a
    collision; then ``+ r_progress (d(p_{n-1}) - d(p_n)) / L - step_cost`` on every step.
    """
    r = weighted_sum(terms, np.asarray(config.reward_weights, dtype=np.float64))
    r = np.where(
        reached_goal, r + config.r_goal, np.where(collided, -np.abs(r) + config.r_collision, r)
    )
    return r + progress_reward(d_prev, d_new, config) - config.step_cost


def progress_reward(d_prev, d_new, config: EnvConfig) -> np.ndarray:
    """The progress shaping ``r_progress (d(p_{n-1}) - d(p_n)) / L`` of :func:`step_reward`."""
    return config.r_progress * ((np.asarray(d_prev, dtype=np.float64) - d_new) / config.path_bound)
