"""What one QR-DQN gradient step costs against one DQN step, by batch size and quantile count:
sb3-contrib's quantile Huber loss compares every pair of quantiles of every sample, so its cost
grows with batch x n_quantiles^2 (why the sb3_qrdqn search space stops at 50 quantiles).

    python bench/quantile_loss_cost.py   (needs the sb3 extra)
"""

from __future__ import annotations

import time

import torch
from sb3_contrib.common.utils import quantile_huber_loss
from torch import nn

ACTIONS, FEATURES, HIDDEN = 5, 251, 128  # the local encoding's width, the baselines' 2 x 128
GRID = [(32, 25), (32, 200), (128, 50), (128, 200), (512, 50), (512, 200)]


def ms_per_step(batch: int, quantiles: int | None, seconds: float = 2.0) -> float:
    """Adam steps on a fresh 2 x 128 network: the quantile loss, or DQN's Huber loss (None)."""
    width = ACTIONS * (quantiles or 1)
    net = nn.Sequential(
        nn.Linear(FEATURES, HIDDEN),
        nn.ReLU(),
        nn.Linear(HIDDEN, HIDDEN),
        nn.ReLU(),
        nn.Linear(HIDDEN, width),
    )
    opt = torch.optim.Adam(net.parameters())
    x, target = torch.randn(batch, FEATURES), torch.randn(batch, quantiles or 1)
    start, n = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        out = net(x).view(batch, quantiles or 1, ACTIONS)[:, :, 0]
        if quantiles is None:
            loss = nn.functional.smooth_l1_loss(out, target)
        else:
            loss = quantile_huber_loss(out, target, sum_over_quantiles=True)
        opt.zero_grad()
        loss.backward()
        opt.step()
        n += 1
    return (time.perf_counter() - start) / n * 1000


def main() -> None:
    torch.set_num_threads(1)
    print(f"{'batch':>6} {'quantiles':>9} {'QR-DQN ms':>10} {'DQN ms':>8} {'x DQN':>7}")
    for batch, quantiles in GRID:
        qr, dqn = ms_per_step(batch, quantiles), ms_per_step(batch, None)
        print(f"{batch:>6} {quantiles:>9} {qr:>10.2f} {dqn:>8.2f} {qr / dqn:>7.1f}")


if __name__ == "__main__":
    main()
