"""A hand-written agent on UAVNav-v0: tabular Q-learning, trained on
``gymnasium.make("uavnav/UAVNav-v0")`` and scored against the exact oracle on held-out maps.

    python examples/custom_agent.py

The table's state is the UAV's cell and which of its four neighbours hold an obstacle, both read
from the observation (the paper's vector: the UAV's x, y, then every obstacle's x, y, each
divided by A - 1, then the signal). It cannot see an obstacle two cells away, so some maps stay
out of its reach: the gap to the oracle shows what seeing the whole map is worth.
UAVNAV_EXAMPLE_STEPS sets the training budget in env steps (default 200,000: under a minute),
UAVNAV_EXAMPLE_MAPS the held-out maps (default 50).
"""

import os

import gymnasium as gym
import numpy as np

import uavnav  # registers uavnav/UAVNav-v0

STEPS = int(os.environ.get("UAVNAV_EXAMPLE_STEPS", 200_000))
MAPS = int(os.environ.get("UAVNAV_EXAMPLE_MAPS", 50))
#: the cell offsets of actions 0-3 (up, right, down, left); 4 hovers
MOVES = ((0, 1), (1, 0), (0, -1), (-1, 0))


class TabularQ:
    """Q(x, y, blocked neighbours, action), learnt by one-step Q-learning."""

    def __init__(self, grid_size: int, n_actions: int, lr=0.1, gamma=0.99, seed=0) -> None:
        self.a, self.lr, self.gamma = grid_size, lr, gamma
        self.q = np.zeros((grid_size, grid_size, 2 ** len(MOVES), n_actions))
        self.rng = np.random.default_rng(seed)

    def state(self, obs: np.ndarray) -> tuple[int, int, int]:
        cells = np.rint(obs[:-1] * (self.a - 1)).astype(int).reshape(-1, 2)
        (x, y), obstacles = cells[0].tolist(), set(map(tuple, cells[1:].tolist()))
        blocked = sum(1 << i for i, (dx, dy) in enumerate(MOVES) if (x + dx, y + dy) in obstacles)
        return x, y, blocked

    def act(self, obs: np.ndarray, epsilon: float) -> int:
        if self.rng.random() < epsilon:
            return int(self.rng.integers(self.q.shape[-1]))
        return self.greedy(obs)

    def greedy(self, obs: np.ndarray) -> int:
        """The policy that is scored: obs -> action."""
        return int(np.argmax(self.q[self.state(obs)]))

    def update(self, obs, action, reward, next_obs, terminated) -> None:
        # a truncation is not an end of the task: bootstrap through it
        target = reward if terminated else reward + self.gamma * self.q[self.state(next_obs)].max()
        q = self.q[self.state(obs)]
        q[action] += self.lr * (target - q[action])


def main() -> None:
    env = gym.make("uavnav/UAVNav-v0")
    agent = TabularQ(env.unwrapped.grid_size, env.action_space.n)
    obs, _ = env.reset(seed=0)
    episodes = 0
    for step in range(STEPS):
        epsilon = max(0.05, 1.0 - step / (0.5 * STEPS))  # linear decay over the first half
        action = agent.act(obs, epsilon)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.update(obs, action, reward, next_obs, terminated)
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            episodes += 1
    ev = uavnav.evaluate_policy(agent.greedy, n_maps=MAPS)
    print(
        f"tabular Q-learning after {STEPS:,} steps ({episodes:,} episodes), {ev.maps} held-out "
        f"maps: success {ev.success_rate:.0%}, collisions {ev.collision_rate:.0%}, "
        f"mean steps {ev.mean_steps:.1f}"
    )
    print(f"return gap to the oracle's optimum: {ev.return_gap:.2f} per episode")


if __name__ == "__main__":
    main()
