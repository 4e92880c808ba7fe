"""Training one seed: run folders, determinism, checkpoints, evaluation, the CLI."""

import csv
import json

import numpy as np
import pytest
import torch

from conftest import TINY
from uavnav import config as C
from uavnav.cli import main
from uavnav.env import UAVNavEnv
from uavnav.training.evaluate import load_run_agent
from uavnav.training.loop import train_run
from uavnav.training.runfolder import METRICS

AGENTS = ["dqn", "double_dqn", "noisy_dqn", "improved_noisy_dqn"]


def tiny(agent, *extra):
    return C.build({}, TINY + list(extra), agent=agent)


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.parametrize("agent", AGENTS)
def test_run_folder_holds_everything(agent, tmp_path):
    result = train_run(tiny(agent), tmp_path, progress=False)
    rows = read_rows(tmp_path / "metrics.csv")
    assert len(rows) == 6 and tuple(rows[0]) == METRICS
    assert int(rows[-1]["env_steps"]) == result.env_steps == sum(int(r["steps"]) for r in rows)
    assert all(1 <= int(r["steps"]) <= 40 for r in rows)
    evals = read_rows(tmp_path / "evaluations.csv")
    assert [int(r["episode"]) for r in evals] == [3, 6]
    assert C.build(C.load_toml(tmp_path / "config.toml")) == tiny(agent)
    assert list((tmp_path / "tb").glob("events.out.tfevents.*"))
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["episode_000003.pt", "episode_000006.pt", "final.pt"]
    state = torch.load(tmp_path / "checkpoints" / "final.pt", weights_only=True)
    assert state["agent_name"] == agent and state["episode"] == 6
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["env_steps"] == result.env_steps


@pytest.mark.parametrize("agent", ["dqn", "improved_noisy_dqn"])
def test_same_seed_same_metrics(agent, tmp_path):
    runs = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        train_run(
            tiny(agent, f"train.seed={seed}"), tmp_path / name, progress=False, tensorboard=False
        )
        rows = read_rows(tmp_path / name / "metrics.csv")
        runs.append([{k: v for k, v in r.items() if k != "wall_time"} for r in rows])
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_grid_observation_trains_exactly_as_the_paper_vector(tmp_path):
    """The local encoder reads the same features off the grid observation as off the paper's
    vector, so the same seed gives the same run (the ablation's improved_grid group relies on
    this), and the observation really differs in length."""
    runs = {}
    for mode in ("paper", "grid"):
        cfg = tiny("improved_noisy_dqn", "train.episodes=12", f"env.obs_mode={mode}")
        train_run(cfg, tmp_path / mode, progress=False, tensorboard=False)
        rows = read_rows(tmp_path / mode / "metrics.csv")
        runs[mode] = [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]
    assert runs["paper"] == runs["grid"]
    assert any(float(r["loss"]) > 0 for r in runs["grid"])  # it learnt, not only acted
    lengths = {
        mode: len(
            UAVNavEnv(config=C.build(C.load_toml(tmp_path / mode / "config.toml")).env).reset(
                seed=0
            )[0]
        )
        for mode in runs
    }
    assert lengths["grid"] == 15 * 15 + 3 and (lengths["paper"] - 3) % 2 == 0
    assert lengths["paper"] != lengths["grid"]


def test_checkpoint_restores_the_greedy_policy(tmp_path):
    result = train_run(tiny("improved_noisy_dqn"), tmp_path, progress=False, tensorboard=False)
    cfg, agent, path = load_run_agent(tmp_path)
    assert path.name == "final.pt"
    from uavnav.training.evaluate import evaluate, held_out_maps

    maps = held_out_maps(cfg.env, cfg.train.eval_maps, cfg.train.eval_seed, cfg.agent.gamma)
    again = evaluate(agent.greedy, cfg.env, maps).to_dict()
    assert again == pytest.approx(result.final_evaluation.to_dict(), nan_ok=True)


def test_a_checkpoint_whose_training_state_is_older_still_gives_its_policy(tmp_path):
    """Only the networks matter to a greedy policy: a final.pt whose optimiser state this uavnav
    cannot read (an older one's) still loads, with the same held-out evaluation."""
    result = train_run(tiny("dqn"), tmp_path, progress=False, tensorboard=False)
    path = tmp_path / "checkpoints" / "final.pt"
    state = torch.load(path, weights_only=True)
    state["agent"]["optimizer"] = {"written by": "an older optimiser"}
    torch.save(state, path)
    cfg, agent, _ = load_run_agent(tmp_path)
    from uavnav.training.evaluate import evaluate, held_out_maps

    maps = held_out_maps(cfg.env, cfg.train.eval_maps, cfg.train.eval_seed, cfg.agent.gamma)
    again = evaluate(agent.greedy, cfg.env, maps).to_dict()
    assert again == pytest.approx(result.final_evaluation.to_dict(), nan_ok=True)


def test_cli_train_then_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "train",
        "--agent",
        "dqn",
        "--episodes",
        "4",
        "--seed",
        "2",
        "--out",
        str(out),
        "--no-progress",
        "--set",
        "train.eval_maps=2",
        "--set",
        "agent.learning_starts=16",
    ]
    assert main(argv) == 0
    assert "run folder:" in capsys.readouterr().out
    assert main(argv) == 2  # a folder holding a run is never silently overwritten
    assert "--overwrite" in capsys.readouterr().err
    png = tmp_path / "traj.png"
    assert main(["evaluate", str(out), "--maps", "3", "--render", str(png)]) == 0
    text = capsys.readouterr().out
    assert "success rate" in text and "optimality gap" in text
    payload = json.loads((out / "evaluation.json").read_text())
    assert payload["maps"] == 3 and png.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["train", "--agent", "dqm", "--out", "x"], "invalid choice"),
        (["train", "--out", "x", "--set", "agent.lrr=1"], "did you mean 'lr'"),
        (["train", "--out", "x", "--episodes", "0"], "train.episodes"),
        (["train", "--out", "x", "--config", "missing.toml"], "not found"),
        (["evaluate", "nowhere"], "not a run folder"),
    ],
)
def test_cli_bad_input(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) if message == "invalid choice" else _noop():
        assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


class _noop:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_corrupt_checkpoint_is_one_clear_error(tmp_path, capsys):
    train_run(tiny("dqn"), tmp_path, progress=False, tensorboard=False)
    (tmp_path / "checkpoints" / "final.pt").write_bytes(b"not a checkpoint")
    assert main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "final.pt" in err and len(err.strip().splitlines()) == 1


def test_cli_trains_several_seeds_into_seed_folders(tmp_path, capsys):
    out = tmp_path / "runs"
    argv = [
        "train",
        "--agent",
        "dqn",
        "--episodes",
        "3",
        "--seeds",
        "0-1",
        "--out",
        str(out),
        "--no-progress",
        "--no-tensorboard",
        "--set",
        "train.eval_maps=2",
        "--set",
        "agent.learning_starts=16",
    ]
    assert main(argv) == 0
    assert capsys.readouterr().out.count("s (its share of the stacked seeds)") == 2
    assert sorted(p.name for p in out.iterdir()) == ["seed-0", "seed-1"]
    assert C.load_toml(out / "seed-1" / "config.toml")["train"]["seed"] == 1
    single = tmp_path / "single"
    assert main(argv[:5] + ["--seed", "1", "--out", str(single)] + argv[9:]) == 0
    assert "share" not in capsys.readouterr().out  # one seed: the process's own time
    batched_rows = read_rows(out / "seed-1" / "metrics.csv")
    single_rows = read_rows(single / "metrics.csv")
    steps = lambda rows: [(r["episode"], r["steps"], r["env_steps"]) for r in rows]  # noqa: E731
    assert steps(batched_rows) == steps(single_rows)  # a stacked seed takes its own run's steps
    assert main(["train", "--out", str(out), "--seeds", "1,1"]) == 2
    assert "distinct" in capsys.readouterr().err


def test_training_leaves_the_process_torch_settings_as_it_found_them(tmp_path):
    """The one thread and the subnormal flush hold for the run only (a later test or library
    call in the same process sees torch's defaults)."""
    from uavnav.training.loop import train_seeds

    threads = torch.get_num_threads()
    subnormal = torch.tensor(1e-39)
    train_run(tiny("dqn", "train.episodes=2"), tmp_path / "single", progress=False)
    assert torch.get_num_threads() == threads
    assert float(subnormal * 2.0) > 0.0  # not flushed to zero
    train_seeds(
        tiny("dqn", "train.episodes=2"), [0, 1], [tmp_path / "a", tmp_path / "b"], progress=False
    )
    assert torch.get_num_threads() == threads
    assert float(subnormal * 2.0) > 0.0


def test_performance_gain_reads_the_success_rate_of_the_last_window_episodes(tmp_path):
    """P_n of g(P) is the success rate over the last train.success_window episodes (not the
    whole history): the alpha logged after each episode is alpha(n) at its last step with
    that P_n."""
    from uavnav.agents.schedules import adaptive_alpha

    cfg = C.build(
        overrides=[
            "env.fixed_obstacles=[]", "env.n_random=0", "env.goal=[2, 2]", "env.max_steps=12",
            "train.episodes=60", "train.success_window=3", "train.eval_every=0",
            "train.eval_maps=2", "agent.learning_starts=16", "agent.warmup_steps=10",
        ],
        agent="improved_noisy_dqn",
    )  # fmt: skip
    train_run(cfg, tmp_path / "run", progress=False, tensorboard=False)
    with (tmp_path / "run" / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    success = [int(r["success"]) for r in rows]
    assert 0 < sum(success) < len(success)  # the run mixes successes and failures
    ac = cfg.agent

    def alpha(row: dict, p: float) -> float:
        return adaptive_alpha(
            int(row["env_steps"]), p, ac.alpha_max, ac.alpha_min, ac.alpha_decay_steps
        )

    whole_history_differs = False
    for n, row in enumerate(rows):
        window = success[max(0, n - 3) : n]
        p = sum(window) / len(window) if window else 0.0
        assert float(row["alpha"]) == pytest.approx(alpha(row, p)), f"episode {n + 1}"
        p_all = sum(success[:n]) / n if n else 0.0
        whole_history_differs |= alpha(row, p_all) != pytest.approx(alpha(row, p))
    assert whole_history_differs  # the run tells the two rules apart


def test_replay_buffer_stores_truncation_as_not_terminal(tmp_path):
    """A time-limit truncation bootstraps: only the last transition of an episode that reached
    the goal or crashed is stored as terminal (checked on the buffer of the resume state)."""
    from uavnav.files import load_checkpoint

    # a run that writes its resume state after episode 8 and is stopped in episode 9
    cut = C.build(
        overrides=[*TINY, "train.episodes=9", "train.checkpoint_every=8", "env.max_steps=30"],
        agent="dqn",
    )
    out = tmp_path / "cut"

    class Stop(Exception):
        pass

    def stop_after_resume_state(seed, episode, env_steps, ev):
        if episode == 9:
            raise Stop

    with pytest.raises(Stop):
        train_run(
            cut, out, progress=False, tensorboard=False, on_evaluation=stop_after_resume_state
        )
    state = load_checkpoint(out / "checkpoints" / "resume.pt")
    terminated = state["buffer"]["terminated"].reshape(-1)[: state["env_steps"]].tolist()
    with (out / "metrics.csv").open() as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["episode"]) <= 8]
    expected = []
    for r in rows:
        ended = int(r["success"]) or int(r["collision"])
        expected += [0.0] * (int(r["steps"]) - 1) + [float(ended)]
    assert len(expected) == len(terminated)
    assert any(int(r["steps"]) == 30 and not int(r["success"]) for r in rows)  # truncations
    assert terminated == expected


#: 5 episodes of 18 steps, the step limit: no obstacles to hit, and the goal 18 steps away is
#: not reached by eps-greedy steps at epsilon near 1 (only 18 up or right moves reach it)
NO_GOAL = [
    "env.grid_size=10", "env.fixed_obstacles=[]", "env.n_random=0", "env.max_steps=18",
    "train.episodes=5", "train.eval_every=0", "train.eval_maps=1", "train.checkpoint_every=0",
    "agent.learning_starts=17", "agent.batch_size=8",
]  # fmt: skip


@pytest.mark.parametrize(
    ("train_every", "gradient_steps", "updates"),
    [
        (1, 1, 73),  # 90 steps; the buffer holds more than 17 from step 18: steps 18..90
        (3, 1, 25),  # steps 18, 21, ..., 90
        (1, 2, 146),  # two updates at each of steps 18..90
    ],
)
def test_updates_follow_learning_starts_train_every_and_gradient_steps(
    tmp_path, train_every, gradient_steps, updates
):
    from uavnav.files import load_checkpoint

    extra = [f"agent.train_every={train_every}", f"agent.gradient_steps={gradient_steps}"]
    result = train_run(
        C.build({}, NO_GOAL + extra, agent="dqn"), tmp_path, progress=False, tensorboard=False
    )
    assert result.env_steps == 90
    final = load_checkpoint(tmp_path / "checkpoints" / "final.pt")
    assert final["agent"]["updates"] == updates


def test_replay_buffer_stores_each_step_as_obs_then_next_obs(tmp_path, monkeypatch):
    """Transition k is (s_k, a_k, r_k, s_k+1): within an episode the next transition starts
    where this one ended, each episode starts at the start cell (0, 0), and the step limit is
    not terminal."""
    from uavnav.agents.buffer import ReplayBuffer
    from uavnav.training import loop

    kept = []

    class Kept(ReplayBuffer):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            kept.append(self)

    monkeypatch.setattr(loop, "ReplayBuffer", Kept)
    train_run(C.build({}, NO_GOAL, agent="dqn"), tmp_path, progress=False, tensorboard=False)
    (buffer,) = kept
    obs, nxt = buffer.observations[0, :90], buffer.next_observations[0, :90]
    assert len(buffer) == 90 and obs.shape == (90, 3)  # [x / 9, y / 9, sigma]: no obstacles
    for k in range(90):
        if k % 18 == 0:
            assert obs[k, :2].tolist() == [0.0, 0.0], k
        else:
            assert obs[k].tolist() == nxt[k - 1].tolist(), k
    moved = np.abs(nxt[:, :2] - obs[:, :2]).sum(axis=1) * 9
    assert set(np.round(moved, 5).tolist()) <= {0.0, 1.0}  # one cell or none per step
    assert buffer.terminated[0, :90].tolist() == [0.0] * 90
