import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch

import uavnav  # noqa: F401  (registers uavnav/UAVNav-v0)
from uavnav import config as C
from uavnav.agents.encoders import ENCODINGS
from uavnav.agents.stacked import EnsembleQNetwork
from uavnav.agents.variants import make_network
from uavnav.training.runfolder import EVAL_FIELDS, METRICS

OBS_DIM, N_ACTIONS, GRID = 97, 5, 15  # 97 = the paper vector with 47 obstacles

#: the tiny training config of the training-loop tests (single-seed and batched)
TINY = [
    "train.episodes=6",
    "train.eval_every=3",
    "train.eval_maps=3",
    "train.checkpoint_every=3",
    "agent.learning_starts=32",
    "agent.batch_size=16",
    "agent.target_update_every=20",
    "agent.warmup_steps=50",
]

#: every network type, and the switches of the noisy ones: (agent, overrides)
NETWORKS = {
    "mlp": ("dqn", []),
    "noisy": ("noisy_dqn", []),  # sigmas learnt
    "noisy_frozen_sigma_head_bias": (
        "noisy_dqn",
        ["agent.learn_sigma=false", "agent.head_bias_sigma=0.3"],
    ),
    # the agent's defaults: a noisy head with head_bias_sigma, frozen sigmas
    "improved": ("improved_noisy_dqn", []),
    "improved_linear_head_learn_sigma": (
        "improved_noisy_dqn",
        ["agent.noisy_head=false", "agent.learn_sigma=true"],
    ),
    "improved_noisy_head_no_skip": (
        "improved_noisy_dqn",
        ["agent.noisy_head=true", "agent.residual=false", "agent.learn_sigma=true"],
    ),
}
NETWORKS.update({f"{e}_encoding": ("double_dqn", [f'agent.encoding="{e}"']) for e in ENCODINGS})


def agent_config(agent, extra=()):
    """The agent section of ``agent`` with the ``--set``-style ``extra`` overrides."""
    return C.build({}, list(extra), agent=agent).agent


def network_config(kind, extra=()):
    """The agent section of :data:`NETWORKS` ``[kind]``, then ``extra``."""
    agent, overrides = NETWORKS[kind]
    return agent_config(agent, list(overrides) + list(extra))


def single_networks(cfg, seeds, obs_dim=OBS_DIM, n_actions=N_ACTIONS, grid=GRID):
    """Each seed's network as ``Agent`` initialises it (``torch.manual_seed(seed)``
    before ``make_network``), without touching the global RNG."""
    nets = []
    with torch.random.fork_rng(devices=[]):
        for seed in seeds:
            torch.manual_seed(seed)
            nets.append(make_network(cfg, obs_dim, n_actions, grid))
    return nets


def stacked_network(cfg, seeds, **kwargs):
    """``(EnsembleQNetwork(singles), singles)`` for ``seeds``."""
    singles = single_networks(cfg, seeds, **kwargs)
    return EnsembleQNetwork(singles), singles


def paper_obs(rng, *shape):
    """Paper vectors: coordinates on the grid (so the encoders read real cells), sigma last."""
    cells = rng.integers(0, GRID, size=(*shape, OBS_DIM - 1)) / (GRID - 1)
    return torch.from_numpy(
        np.concatenate([cells, rng.random((*shape, 1))], axis=-1).astype(np.float32)
    )


@pytest.fixture
def one_thread():
    """``torch.set_num_threads(1)`` for the test (the bit-for-bit claims are made there)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def make_env():
    """``make_env(**kwargs)``: the unwrapped UAVNav env built through ``gymnasium.make``."""
    envs = []

    def factory(**kwargs):
        env = gym.make("uavnav/UAVNav-v0", **kwargs)
        envs.append(env)
        return env.unwrapped

    yield factory
    for env in envs:
        env.close()


# ---------------------------------------------------------------- fake run folders (reports)
EPISODES = 60
PROFILES = {  # agent: episode from which it flies the shortest path (None: never)
    "dqn": None,
    "double_dqn": None,
    "noisy_dqn": 30,
    "improved_noisy_dqn": 8,
}


def write_csv(path, fields, rows):
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fields)
        writer.writeheader()
        writer.writerows(rows)


def unequal_length_agents():
    """Two agents' report statistics, two seeds each: DQN's ran 60 episodes and never solved,
    Improved's ran 100 and solved at episodes 20 and 40 (only the solve episode is a number)."""
    from uavnav.experiments.report.metrics import AgentStats, RunStats

    def seed(i, episodes, solve_episode):
        return RunStats(i, episodes, 100, 500, *[float("nan")] * 12, solve_episode)

    return {
        "dqn": AgentStats("dqn", n=2, episodes=60, runs=(seed(0, 60, None), seed(1, 60, None))),
        "improved_noisy_dqn": AgentStats(
            "improved_noisy_dqn", n=2, episodes=100, runs=(seed(0, 100, 20), seed(1, 100, 40))
        ),
    }


def fake_run(folder, agent, seed, learned_from, finished=True, episodes=EPISODES):
    """A run folder as `uavnav train` writes it, with made-up metrics."""
    run = folder / "runs" / agent / f"seed-{seed}"
    run.mkdir(parents=True)
    cfg = C.build(
        {},
        [
            f"train.episodes={episodes}",
            f"train.seed={seed}",
            "train.eval_maps=3",
            "train.eval_every=20",
        ],
        agent=agent,
    )
    (run / "config.toml").write_text(C.to_toml(cfg))
    rng = np.random.default_rng(seed + 10 * len(agent))
    rows, total = [], 0
    for e in range(1, episodes + 1):
        late = learned_from is not None and e >= learned_from + seed
        steps = 28 if late else int(rng.choice([40, 40, 40, 36]))
        success = steps == 28
        total += steps
        rows.append(
            {
                "episode": e,
                "return": (100.0 if success else 0.0) - steps + rng.normal(0, 2),
                "steps": steps,
                "success": int(success),
                "collision": int(steps == 36),
                "min_signal": 0.5,
                "max_progress": 28 if success else 10,
                "alpha": 0.5,
                "epsilon": 0.1,
                "lr": 3e-4,
                "loss": 0.1,
                "smoothed_loss": 0.1,
                "env_steps": total,
                "wall_time": e * 0.01,
            }
        )
    write_csv(run / "metrics.csv", METRICS, rows if finished else rows[: episodes // 2])
    good = learned_from is not None
    evaluation = {
        "maps": 3,
        "success_rate": 1.0 if good else 0.0,
        "collision_rate": 0.0,
        "mean_steps": 28.0 if good else 40.0,
        "mean_return": 70.0 if good else -40.0,
        "optimality_gap": 0.0 if good else float("nan"),
        "return_gap": 1.0,
    }
    write_csv(
        run / "evaluations.csv",
        EVAL_FIELDS,
        [{"episode": e, "env_steps": e * 35, **evaluation} for e in (20, 40, 60)],
    )
    if finished:
        summary = {
            "agent": agent,
            "seed": seed,
            "episodes": episodes,
            "env_steps": total,
            "wall_time": 1.5,
            "final_evaluation": evaluation,
        }
        (run / "summary.json").write_text(json.dumps(summary, indent=2))
    return run


def fake_reproduction(folder, agents, seeds=(0, 1)):
    meta = {
        "command": "uavnav reproduce --preset smoke --out " + str(folder),
        "preset": "smoke",
        "agents": list(agents),
        "seeds": list(seeds),
        "episodes": EPISODES,
        "overrides": [],
        "started": "2026-01-01T00:00:00+00:00",
        "finished": "2026-01-01T00:01:00+00:00",
        "wall_time_s": 61.5,
        "versions": {"python": "3.11", "torch": "2.x"},
        "machine": {"platform": "Linux", "processor": "x86_64", "cpus": 2, "python": "3.11"},
    }
    (folder / "reproduce.json").parent.mkdir(parents=True, exist_ok=True)
    (folder / "reproduce.json").write_text(json.dumps(meta))


# ---------------------------------------------------------------- tiny trained runs (API, CLI)
#: uavnav.train keywords of the session's trained runs: a few seconds each
TINY_RUN = dict(
    episodes=3,
    eval_every=0,
    eval_maps=2,
    checkpoint_every=0,
    learning_starts=16,
    batch_size=16,
)
TINY_RUN_EXTRA = {"sb3_dqn": dict(buffer_size=500)}


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory):
    """``trained_run(agent)``: a run folder of ``agent`` trained by ``uavnav.train`` on
    :data:`TINY_RUN`, once per session; copy it before changing or removing anything in it."""
    runs = {}

    def get(agent="dqn"):
        if agent not in runs:
            out = tmp_path_factory.mktemp(agent) / "run"
            extra = TINY_RUN_EXTRA.get(agent, {})
            uavnav.train(agent=agent, out=out, tensorboard=False, **TINY_RUN, **extra)
            runs[agent] = out
        return runs[agent]

    return get
