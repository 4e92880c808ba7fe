"""The Stable-Baselines3 baselines: the run folder, the field mapping, seeding, the hook and
truncation (uavnav.baselines.sb3)."""

import csv
import json
import math
import os
import signal
import threading
import time

import numpy as np
import pytest
import torch

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from sb3_contrib import QRDQN  # noqa: E402
from stable_baselines3 import DQN, PPO  # noqa: E402
from stable_baselines3.common.type_aliases import TrainFrequencyUnit  # noqa: E402

from uavnav import config as C  # noqa: E402
from uavnav.api.runs import train_runs  # noqa: E402
from uavnav.baselines.sb3 import build_model, make_vec_env, timestep_bound, train_sb3  # noqa: E402
from uavnav.baselines.sb3_parts import StepCallback  # noqa: E402
from uavnav.cli import main  # noqa: E402
from uavnav.training.evaluate import Evaluation  # noqa: E402
from uavnav.training.loop import seed_config  # noqa: E402
from uavnav.training.runfolder import METRICS  # noqa: E402

MODELS = {"sb3_ppo": PPO, "sb3_dqn": DQN, "sb3_qrdqn": QRDQN}
#: tiny budgets: 9 episodes of at most 40 steps, an evaluation every 3 on 3 maps
RUN = ["train.episodes=9", "train.eval_every=3", "train.eval_maps=3", "train.checkpoint_every=3"]
SMALL = {  # each algorithm's knobs, shrunk so that it updates within the budget
    "sb3_ppo": ["sb3.ppo_n_envs=2", "sb3.n_steps=32", "agent.batch_size=16", "sb3.n_epochs=2"],
    "sb3_dqn": ["agent.buffer_size=500", "agent.learning_starts=30", "agent.batch_size=16"],
    "sb3_qrdqn": [
        "agent.buffer_size=500",
        "agent.learning_starts=30",
        "agent.batch_size=16",
        "sb3.n_quantiles=8",
    ],
}


def tiny(agent, *extra):
    return C.build({}, [*RUN, *SMALL[agent], *extra], agent=agent)


def read_rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def running_threads():
    return [t for t in threading.enumerate() if t is not threading.main_thread() and t.is_alive()]


def without_wall_time(rows):
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


def cli_train(agent, out, *extra):
    sets = [a for s in [*RUN, *SMALL[agent], *extra] for a in ("--set", s)]
    argv = ["train", "--agent", agent, "--out", str(out), "--no-progress", *sets]
    return main(argv)


@pytest.mark.parametrize("agent", list(MODELS))
def test_cli_train_writes_a_run_folder(agent, tmp_path, capsys):
    assert cli_train(agent, tmp_path / "run") == 0
    assert f"{agent} seed 0: 9 episodes" in capsys.readouterr().out
    run = tmp_path / "run"
    rows = read_rows(run / "metrics.csv")
    assert len(rows) == 9 and tuple(rows[0]) == METRICS
    assert [int(r["episode"]) for r in rows] == list(range(1, 10))
    assert all(1 <= int(r["steps"]) <= 40 for r in rows)
    assert all(r["alpha"] == "nan" for r in rows)
    assert all((r["epsilon"] == "nan") == (agent == "sb3_ppo") for r in rows)
    assert any(r["loss"] != "nan" for r in rows)  # SB3 trained within the budget
    steps = [int(r["env_steps"]) for r in rows]
    assert steps == sorted(steps)
    if agent != "sb3_ppo":  # one env: the counter is the sum of the episodes' steps
        assert steps[-1] == sum(int(r["steps"]) for r in rows)
    evals = read_rows(run / "evaluations.csv")
    assert [int(r["episode"]) for r in evals] == [3, 6, 9]
    assert all(int(r["maps"]) == 3 for r in evals)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["agent"] == agent and summary["episodes"] == 9
    assert summary["env_steps"] == steps[-1]
    assert summary["final_evaluation"]["success_rate"] == float(evals[-1]["success_rate"])
    assert C.build(C.load_toml(run / "config.toml")) == tiny(agent)
    assert list((run / "tb").glob("events.out.tfevents.*"))
    names = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert names == ["episode_000003.zip", "episode_000006.zip", "episode_000009.zip", "final.zip"]
    model = MODELS[agent].load(run / "checkpoints" / "final.zip", device="cpu")
    obs = make_vec_env(tiny(agent)).reset()
    assert model.predict(obs, deterministic=True)[0].shape == (obs.shape[0],)


def test_several_seeds_train_one_after_the_other(tmp_path, capsys):
    assert cli_train("sb3_dqn", tmp_path, "train.episodes=4") == 0  # the folder holds a run
    out = tmp_path / "seeds"
    sets = [a for s in [*RUN, *SMALL["sb3_dqn"], "train.episodes=4"] for a in ("--set", s)]
    argv = ["train", "--agent", "sb3_dqn", "--seeds", "0,1", "--out", str(out), "--no-progress"]
    assert main([*argv, *sets]) == 0
    for seed in (0, 1):
        cfg = C.build(C.load_toml(out / f"seed-{seed}" / "config.toml"))
        assert cfg.train.seed == seed and (out / f"seed-{seed}" / "summary.json").is_file()
    one = read_rows(tmp_path / "metrics.csv")
    zero = read_rows(out / "seed-0" / "metrics.csv")
    assert without_wall_time(one) == without_wall_time(zero)  # seed 0 of --seeds 0,1


@pytest.mark.parametrize("agent", list(MODELS))
def test_same_seed_same_metrics(agent, tmp_path):
    runs = []
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        cfg = tiny(agent, f"train.seed={seed}", "train.episodes=6")
        train_sb3(cfg, tmp_path / name, progress=False, tensorboard=False)
        runs.append(without_wall_time(read_rows(tmp_path / name / "metrics.csv")))
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_dqn_fields_map_onto_sb3s_arguments():
    cfg = C.build(
        {},
        [
            "train.episodes=100",  # T_total = 4000
            "agent.lr=0.002",
            "agent.gamma=0.95",
            "agent.batch_size=48",
            "agent.buffer_size=5000",
            "agent.learning_starts=7",
            "agent.train_every=3",
            "agent.gradient_steps=2",
            "agent.target_update_every=250",
            "agent.eps_start=0.9",
            "agent.eps_end=0.1",
            "agent.eps_decay_steps=1000",
            "agent.grad_clip=4",
            "agent.hidden=32",
        ],
        agent="sb3_dqn",
    )
    model = build_model(cfg, make_vec_env(cfg))
    assert isinstance(model, DQN)
    assert model.learning_rate == 0.002 and model.lr_schedule(1.0) == 0.002
    assert (model.gamma, model.batch_size, model.buffer_size) == (0.95, 48, 5000)
    assert (model.learning_starts, model.train_freq.frequency, model.gradient_steps) == (7, 3, 2)
    assert model.train_freq.unit == TrainFrequencyUnit.STEP
    assert (model.target_update_interval, model.tau, model.max_grad_norm) == (250, 1.0, 4.0)
    assert model.exploration_fraction == 1000 / 4000
    remaining = lambda step: 1 - step / timestep_bound(cfg)  # noqa: E731  (SB3's progress)
    assert model.exploration_schedule(remaining(0)) == pytest.approx(0.9)
    assert model.exploration_schedule(remaining(500)) == pytest.approx(0.5)
    assert model.exploration_schedule(remaining(1000)) == pytest.approx(0.1)
    assert model.exploration_schedule(remaining(3000)) == pytest.approx(0.1)
    assert timestep_bound(cfg) == cfg.total_steps == 4000
    # our encoder, then 2 x hidden: the local view of the 15 x 15 grid is 225 + 25 + 1 wide
    linears = [m for m in model.q_net.q_net if hasattr(m, "weight")]
    assert [tuple(m.weight.shape) for m in linears] == [(32, 251), (32, 32), (5, 32)]
    soft = build_model(
        C.build({}, ["agent.target_update=soft", "agent.tau=0.02"], agent="sb3_dqn"),
        make_vec_env(cfg),
    )
    assert (soft.tau, soft.target_update_interval) == (0.02, 1)
    off = build_model(C.build({}, ["agent.grad_clip=0"], agent="sb3_dqn"), make_vec_env(cfg))
    assert off.max_grad_norm == math.inf


SB3_DEFAULTS = {  # each algorithm's constructor defaults, read off the installed packages
    "sb3_dqn": (DQN, ["learning_rate", "buffer_size", "learning_starts", "batch_size", "tau",
                      "gamma", "gradient_steps", "target_update_interval",
                      "exploration_fraction", "exploration_initial_eps",
                      "exploration_final_eps", "max_grad_norm"]),
    "sb3_qrdqn": (QRDQN, ["learning_rate", "buffer_size", "learning_starts", "batch_size",
                          "tau", "gamma", "gradient_steps", "target_update_interval",
                          "exploration_fraction", "exploration_initial_eps",
                          "exploration_final_eps", "max_grad_norm"]),
    "sb3_ppo": (PPO, ["learning_rate", "n_steps", "batch_size", "n_epochs", "gamma",
                      "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm"]),
}  # fmt: skip


@pytest.mark.parametrize("agent", list(SB3_DEFAULTS))
def test_each_baselines_defaults_are_sb3s(agent):
    """At its defaults (a 5000-episode run), each baseline is built with SB3's own defaults."""
    import inspect

    cls, names = SB3_DEFAULTS[agent]
    signature = inspect.signature(cls.__init__).parameters
    cfg = C.build({}, [], agent=agent)
    small = C.build({}, ["agent.buffer_size=1000"] if agent != "sb3_ppo" else [], agent=agent)
    model = build_model(small, make_vec_env(small))  # a small buffer spares the memory
    for name in names:
        want = signature[name].default
        got = cfg.agent.buffer_size if name == "buffer_size" else getattr(model, name)
        assert got == (want if want is None else pytest.approx(want)), name
    if agent != "sb3_ppo":
        assert model.train_freq.frequency == signature["train_freq"].default == 4
    if agent == "sb3_qrdqn":
        assert model.policy.n_quantiles == 200


def test_ppo_fields_map_onto_sb3s_arguments():
    cfg = C.build(
        {},
        [
            "train.episodes=10",
            "agent.lr=0.001",
            "agent.gamma=0.97",
            "agent.batch_size=40",
            "agent.grad_clip=0.8",
            "sb3.ppo_n_envs=4",
            "sb3.n_steps=20",
            "sb3.n_epochs=3",
            "sb3.ent_coef=0.01",
            "sb3.clip_range=0.3",
            "sb3.gae_lambda=0.9",
            "sb3.vf_coef=0.7",
        ],
        agent="sb3_ppo",
    )
    model = build_model(cfg, make_vec_env(cfg))
    assert isinstance(model, PPO) and model.n_envs == 4
    assert (model.learning_rate, model.gamma, model.batch_size) == (0.001, 0.97, 40)
    assert (model.n_steps, model.n_epochs, model.ent_coef) == (20, 3, 0.01)
    assert (model.clip_range(1.0), model.gae_lambda, model.vf_coef) == (0.3, 0.9, 0.7)
    assert model.max_grad_norm == 0.8
    off = C.build({}, ["agent.grad_clip=0", "sb3.ppo_n_envs=1"], agent="sb3_ppo")
    assert build_model(off, make_vec_env(off)).max_grad_norm == math.inf  # 0: not clipped
    # 10 episodes over 4 envs: each env may run 3 full-length episodes
    assert timestep_bound(cfg) == 4 * 40 * 3


def test_qrdqn_reads_its_quantiles_and_turns_clipping_off_with_0():
    cfg = C.build({}, ["agent.buffer_size=1000", "sb3.n_quantiles=17"], agent="sb3_qrdqn")
    model = build_model(cfg, make_vec_env(cfg))
    assert model.policy.n_quantiles == 17 and model.max_grad_norm is None
    clipped = C.build({}, ["agent.buffer_size=1000", "agent.grad_clip=2"], agent="sb3_qrdqn")
    assert build_model(clipped, make_vec_env(clipped)).max_grad_norm == 2.0


@pytest.mark.parametrize(
    ("agent", "field"),
    [
        ("sb3_dqn", "agent.noisy_head=true"),
        ("sb3_dqn", 'agent.network="improved"'),
        ("sb3_dqn", "agent.double=true"),
        ("sb3_qrdqn", 'agent.loss="mse"'),
        ("sb3_qrdqn", "agent.alpha_min=0.2"),
        ("sb3_ppo", "agent.buffer_size=1000"),
        ("sb3_ppo", "agent.eps_end=0.1"),
        ("sb3_ppo", 'agent.lr_schedule="warmup_cosine"'),
    ],
)
def test_a_field_the_baseline_does_not_read_is_refused_in_one_line(agent, field, tmp_path, capsys):
    argv = ["train", "--agent", agent, "--episodes", "3", "--out", str(tmp_path), "--set", field]
    assert main(argv) == 2
    err = capsys.readouterr().err
    name = field.split("=")[0]
    assert f"{name}: {agent} does not read this field" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "metrics.csv").exists()


#: two values of each string field (a test takes the one that is not the default)
STRINGS = {"network": ("mlp", "noisy"), "encoding": ("local", "raw"),
           "exploration": ("epsilon", "noise"), "target_update": ("hard", "soft"),
           "loss": ("mse", "huber"), "lr_schedule": ("constant", "warmup_cosine")}  # fmt: skip


@pytest.mark.parametrize("agent", C.SB3_AGENTS)
def test_every_field_not_read_is_refused(agent):
    """Each baseline reads the fields SB3_READS lists and refuses a change of any other."""
    base = C.build({}, [], agent=agent).agent
    for f in C.AgentConfig.__dataclass_fields__:
        if f in ("name", "device"):
            continue
        value = getattr(base, f)
        if isinstance(value, bool):
            other = not value
        elif isinstance(value, str):
            other = next(v for v in STRINGS[f] if v != value)
        elif isinstance(value, int):
            other = value + 1
        else:
            other = value / 2 if value else 0.1
        if f in C.SB3_READS[agent]:
            assert getattr(C.build({"agent": {f: other}}, [], agent=agent).agent, f) == other
        else:
            with pytest.raises(ValueError, match=rf"^agent\.{f}: {agent} does not read"):
                C.build({"agent": {f: other}}, [], agent=agent)


def test_a_short_run_is_accepted(tmp_path, capsys):
    """20 episodes: the warm-up check of warmup_cosine schedules does not apply (constant lr)."""
    argv = ["train", "--agent", "sb3_ppo", "--episodes", "20", "--out", str(tmp_path)]
    assert main([*argv, "--set", "train.eval_maps=2", "--no-progress"]) == 0
    assert capsys.readouterr().err == ""
    assert len(read_rows(tmp_path / "metrics.csv")) == 20


def test_the_evaluation_hook_sees_each_evaluation_and_can_stop_the_run(tmp_path):
    calls = []
    cfg = tiny("sb3_dqn", "train.seed=5")
    train_sb3(cfg, tmp_path / "a", progress=False, on_evaluation=lambda *a: calls.append(a))
    evals = read_rows(tmp_path / "a" / "evaluations.csv")
    assert [(s, e, n) for s, e, n, _ in calls] == [
        (5, int(r["episode"]), int(r["env_steps"])) for r in evals
    ]
    assert all(isinstance(ev, Evaluation) for *_, ev in calls)
    assert calls[-1][3].success_rate == float(evals[-1]["success_rate"])

    class Stop(Exception):
        pass

    def stop_at_6(seed, episode, env_steps, evaluation):
        if episode == 6:
            raise Stop

    with pytest.raises(Stop):
        train_sb3(cfg, tmp_path / "b", progress=False, on_evaluation=stop_at_6)
    rows = read_rows(tmp_path / "b" / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == list(range(1, 7))
    assert len(read_rows(tmp_path / "b" / "evaluations.csv")) == 2
    assert not (tmp_path / "b" / "summary.json").exists()
    if os.path.isdir("/proc/self/fd"):  # the logs are closed
        held = {os.path.realpath(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")}
        assert not [p for p in held if p.startswith(str((tmp_path / "b").resolve()))]


@pytest.mark.parametrize("agent", list(MODELS))
def test_watched_seeds_take_turns_and_each_is_its_run_alone(agent, tmp_path):
    # A hook over two seeds sees both at an episode before either goes on, and each seed's
    # logs are those of the same seed trained alone (its global RNG state kept across turns).
    cfg = tiny(agent)
    calls = []
    outs = [tmp_path / "both" / f"seed-{s}" for s in (3, 4)]
    results = train_runs(
        cfg,
        [3, 4],
        outs,
        progress=False,
        tensorboard=False,
        on_evaluation=lambda *a: calls.append(a),
    )
    assert [r.out for r in results] == outs
    assert [(s, e) for s, e, *_ in calls] == [(s, e) for e in (3, 6, 9) for s in (3, 4)]
    for seed, out in zip((3, 4), outs, strict=True):
        train_sb3(
            seed_config(cfg, seed), tmp_path / f"alone-{seed}", progress=False, tensorboard=False
        )
        for log in ("metrics.csv", "evaluations.csv"):
            together = without_wall_time(read_rows(out / log))
            alone = without_wall_time(read_rows(tmp_path / f"alone-{seed}" / log))
            assert together == alone, (seed, log)
    assert not running_threads()


def test_an_exception_in_one_watched_seed_stops_them_all(tmp_path):
    class Stop(Exception):
        pass

    def stop_seed_4_at_6(seed, episode, env_steps, evaluation):
        if (seed, episode) == (4, 6):
            raise Stop

    outs = [tmp_path / f"seed-{s}" for s in (3, 4)]
    with pytest.raises(Stop):
        train_runs(
            tiny("sb3_dqn"),
            [3, 4],
            outs,
            progress=False,
            tensorboard=False,
            on_evaluation=stop_seed_4_at_6,
        )
    assert not running_threads()
    for out in outs:  # seed 3 waited at episode 6 for seed 4 and went no further
        assert [int(r["episode"]) for r in read_rows(out / "metrics.csv")] == list(range(1, 7))
        assert not (out / "summary.json").exists()


def test_ctrl_c_stops_watched_seeds_at_once(tmp_path):
    # the signal reaches the main thread, which waits for the seeds' threads: they stop at
    # their next step, their logs closed, and the KeyboardInterrupt is raised
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    # armed once a seed has trained: a timer from the start can expire while models are built
    def arm_once(*evaluation):
        if not armed_at:
            armed_at.append(time.perf_counter())
            signal.setitimer(signal.ITIMER_REAL, 0.5)

    armed_at: list[float] = []
    previous = signal.signal(signal.SIGALRM, interrupt)
    outs = [tmp_path / f"seed-{s}" for s in (3, 4)]
    try:
        with pytest.raises(KeyboardInterrupt):
            train_runs(
                tiny("sb3_dqn", "train.episodes=100000"),
                [3, 4],
                outs,
                progress=False,
                tensorboard=False,
                on_evaluation=arm_once,
            )
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    assert time.perf_counter() - armed_at[0] < 30
    assert not running_threads()
    assert read_rows(outs[0] / "metrics.csv")  # seed 3 trained, its rows flushed on closing


def test_a_truncation_is_not_stored_as_terminal(tmp_path):
    """The env truncates at max_steps itself; SB3 sees TimeLimit.truncated with the
    terminal_observation, stores the transition as done but timed out, and samples it with
    done = 0, so the target bootstraps from the last observation."""
    cfg = tiny("sb3_dqn", "agent.learning_starts=400", "agent.buffer_size=5000")  # no updates
    env = make_vec_env(cfg)
    model = build_model(cfg, env)
    infos = []
    model.learn(400, callback=StepCallback(lambda i, n: infos.append(i[0].copy()) or True))
    rb = model.replay_buffer
    assert rb.pos == len(infos) == 400
    truncated = np.array([bool(i["TimeLimit.truncated"]) for i in infos])
    ended = np.array(["terminal_observation" in i for i in infos])
    terminated = np.array([i["collision"] or i["is_success"] for i in infos])
    assert truncated.any() and (ended & ~truncated).any()  # both kinds of episode end occur
    assert np.array_equal(truncated, ended & ~terminated)
    assert all(i["step"] == cfg.env.max_steps for i in np.array(infos)[truncated])
    assert np.array_equal(rb.dones[:400, 0], ended)
    assert np.array_equal(rb.timeouts[:400, 0], truncated)
    samples = rb._get_samples(np.arange(400))
    assert np.array_equal(samples.dones.numpy()[:, 0], ended & ~truncated)
    last = np.flatnonzero(truncated)[0]
    assert np.array_equal(rb.next_observations[last, 0], infos[last]["terminal_observation"])


def test_resume_starts_an_sb3_run_again(tmp_path, capsys):
    assert cli_train("sb3_dqn", tmp_path, "train.episodes=3") == 0
    (tmp_path / "summary.json").unlink()  # as if killed before the end
    assert main(["train", "--resume", "--out", str(tmp_path), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("cannot resume exactly; starting it again from episode 1") == 1
    assert len(read_rows(tmp_path / "metrics.csv")) == 3
    assert (tmp_path / "summary.json").is_file()


def test_the_report_reads_an_sb3_group_as_a_row(tmp_path):
    from uavnav.experiments.report import write_report
    from uavnav.experiments.reproduce import load_preset, reproduce

    preset = tmp_path / "tiny.toml"
    preset.write_text(
        '[reproduce]\nagents = ["sb3_dqn", "dqn"]\nseeds = [0]\nepisodes = 4\n\n'
        "[train]\neval_every = 2\neval_maps = 3\n\n"
        "[agent]\nlearning_starts = 30\nbatch_size = 16\nbuffer_size = 500\n"
    )
    out = tmp_path / "out"
    reproduce(out, load_preset(str(preset)), workers=1, progress=False, report=False)
    run = out / "runs" / "sb3_dqn" / "seed-0"
    assert (run / "checkpoints" / "final.zip").is_file()
    assert len(read_rows(run / "metrics.csv")) == 4
    text = write_report(out).read_text()
    assert "| DQN (SB3) | 1 |" in text and "| DQN | 1 |" in text


def test_reproduce_plans_one_job_per_sb3_seed(tmp_path):
    """Our agents' seeds share a batched job; an SB3 baseline's seeds (trained one after
    another in a job) are a job each, so that the workers share them out."""
    from uavnav.experiments.reproduce import load_preset, plan_jobs

    preset = tmp_path / "tiny.toml"
    preset.write_text('[reproduce]\nagents = ["dqn", "sb3_dqn"]\nseeds = [0, 1, 2]\nepisodes = 3\n')
    jobs = plan_jobs(tmp_path / "out", load_preset(str(preset)), workers=2)
    assert sorted((j.agent, j.seeds) for j in jobs) == [
        ("dqn", (0, 1, 2)),
        ("sb3_dqn", (0,)),
        ("sb3_dqn", (1,)),
        ("sb3_dqn", (2,)),
    ]


def test_reproduce_starts_an_interrupted_sb3_run_again(tmp_path, capsys):
    from uavnav.experiments.reproduce import _run_job, load_preset, plan_jobs, reproduce

    preset = tmp_path / "tiny.toml"
    preset.write_text(
        '[reproduce]\nagents = ["sb3_dqn"]\nseeds = [0]\nepisodes = 3\n\n'
        "[train]\neval_maps = 3\n\n[agent]\nlearning_starts = 30\nbuffer_size = 500\n"
    )
    plan, out = load_preset(str(preset)), tmp_path / "out"
    reproduce(out, plan, workers=1, progress=False, report=False)
    run = out / "runs" / "sb3_dqn" / "seed-0"
    (run / "summary.json").unlink()  # as if killed before the end
    capsys.readouterr()
    (job,) = plan_jobs(out, plan, workers=1)
    assert not job.resume  # no resume checkpoint: the job trains from episode 1
    _run_job(job)
    assert capsys.readouterr().err.count("cannot resume exactly") == 1
    assert len(read_rows(run / "metrics.csv")) == 3 and (run / "summary.json").is_file()


@pytest.mark.parametrize("agent", C.SB3_AGENTS)
def test_the_search_space_samples_only_accepted_configs(agent):
    """Every combination a study can draw from the packaged space builds (random draws and the
    corners: all lows, all highs)."""
    import tomllib
    from importlib import resources

    text = (resources.files("uavnav") / "configs" / "spaces" / f"{agent}.toml").read_text()
    space = tomllib.loads(text)
    assert space.pop("agent") == agent and text.startswith(f"# Search space of {agent}")
    rng = np.random.default_rng(0)

    def draw(table, mode):
        values = table.get("choices") or table.get("int") or table["float"]
        if mode != "random":
            return values[0 if mode == "low" else -1]
        if "choices" in table:
            return values[int(rng.integers(len(values)))]
        if "int" in table:
            return int(rng.integers(values[0], values[1] + 1))
        return float(rng.uniform(*values))

    for mode in ["low", "high", *["random"] * 200]:
        sets = {}
        for key, table in space.items():
            section, name = key.split(".")
            sets.setdefault(section, {})[name] = draw(table, mode)
        cfg = C.build(sets, [], agent=agent)
        assert cfg.agent.name == agent


@pytest.mark.parametrize(
    ("agent", "missing", "message"),
    [
        ("sb3_dqn", "stable_baselines3", "agent.name: sb3_dqn needs Stable-Baselines3"),
        ("sb3_qrdqn", "sb3_contrib", "agent.name: sb3_qrdqn needs sb3-contrib"),
    ],
)
def test_without_the_package_one_line_says_what_to_install(
    agent, missing, message, tmp_path, capsys, monkeypatch
):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == missing else find_spec(name)
    )
    assert main(["train", "--agent", agent, "--episodes", "2", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert message in err and 'pip install "uavnav[sb3]"' in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "metrics.csv").exists()


def test_the_cli_offers_every_agent():
    from uavnav.cli import AGENT_CHOICES

    assert AGENT_CHOICES == C.AGENT_NAMES and set(C.SB3_AGENTS) <= set(C.AGENT_DEFAULTS)


def test_watched_seeds_flush_denormals_as_a_run_alone_does(tmp_path, monkeypatch):
    import uavnav.baselines.sb3 as sb3

    seen = []
    real = sb3._train_sb3

    def spy(*args, **kwargs):
        seen.append((torch.tensor([1e-39]) * 1.0).item())  # 0 when subnormals are flushed
        return real(*args, **kwargs)

    monkeypatch.setattr(sb3, "_train_sb3", spy)
    outs = [tmp_path / f"seed-{s}" for s in (3, 4)]
    cfg = tiny("sb3_dqn", "train.episodes=3")
    train_runs(cfg, [3, 4], outs, progress=False, tensorboard=False, on_evaluation=lambda *a: None)
    assert seen == [0.0, 0.0]


class _Model:
    """What the episode log reads of an SB3 model: its update count, the loss it logged."""

    def __init__(self):
        from types import SimpleNamespace

        self._n_updates, self.exploration_rate = 0, 0.5
        self.logger = SimpleNamespace(name_to_value={})
        self.policy = SimpleNamespace(optimizer=SimpleNamespace(param_groups=[{"lr": 1e-3}]))

    def update(self, loss):
        self._n_updates += 1
        self.logger.name_to_value["train/loss"] = loss


def _episode_log(cfg, model):
    """The per-step episode log of a run, its rows collected (no evaluations, no checkpoints)."""
    from types import SimpleNamespace

    from uavnav.baselines.sb3 import _Episodes

    rows = []
    folder = SimpleNamespace(
        episode=rows.append, evaluation_due=lambda e: False, checkpoint_due=lambda e: False
    )
    return _Episodes(cfg, folder, model, None, None, None), rows


#: the info of an episode's last step
END = {
    "uavnav_episode": dict(
        ep_return=1.0, steps=3, success=False, collision=False, min_signal=0.5, max_progress=2
    )
}


def test_an_episodes_loss_is_the_mean_of_the_updates_during_it():
    model = _Model()
    log, rows = _episode_log(tiny("sb3_dqn"), model)
    model.update(2.0)
    log.after_step([{}], 1)
    log.after_step([{}], 2)  # a step without an update
    model.update(4.0)
    log.after_step([END], 3)
    log.after_step([END], 4)  # an episode without an update
    assert rows[0]["loss"] == 3.0 and math.isnan(rows[1]["loss"])
    assert [r["env_steps"] for r in rows] == [3, 4]


def test_the_budget_ends_learn_at_its_last_episode_within_a_step():
    """Two envs ending on the step that completes the budget: the second episode is not
    logged, and learn stops there."""
    log, rows = _episode_log(tiny("sb3_ppo", "train.episodes=2"), _Model())
    assert log.after_step([END, {}], 1) is True
    assert log.after_step([END, END], 2) is False
    assert [r["episode"] for r in rows] == [1, 2] and log.done == 2


def test_the_evaluations_are_our_agents_evaluation_of_the_deterministic_policy(tmp_path):
    """On the held-out maps of train.eval_seed, as for our agents: the final model's
    evaluation is what summary.json holds."""
    from uavnav.files import json_text
    from uavnav.training.evaluate import evaluate, held_out_maps

    cfg = tiny("sb3_dqn", "train.episodes=3", "train.seed=2")
    train_sb3(cfg, tmp_path, progress=False, tensorboard=False)
    model = DQN.load(tmp_path / "checkpoints" / "final.zip", device="cpu")
    maps = held_out_maps(cfg.env, cfg.train.eval_maps, cfg.train.eval_seed, cfg.agent.gamma)
    ev = evaluate(lambda obs: model.predict(obs, deterministic=True)[0], cfg.env, maps)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["final_evaluation"] == json.loads(json_text(ev.to_dict()))


def test_an_sb3_checkpoint_cut_off_while_saved_leaves_the_one_before(tmp_path):
    from uavnav.baselines.sb3 import Sb3RunFolder

    path = tmp_path / "final.zip"
    path.write_bytes(b"the checkpoint before")

    class CutOff:
        def save(self, target):  # as SB3's save: a path or a binary file
            fh = open(target, "wb") if isinstance(target, os.PathLike) else target  # noqa: SIM115
            fh.write(b"half a model")
            fh.flush()
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Sb3RunFolder(tmp_path / "run", tiny("sb3_dqn")).save_model(CutOff(), path, 9, 300)
    assert path.read_bytes() == b"the checkpoint before"


def test_the_encoder_reads_the_envs_grid_size():
    # the local view of a 20 x 20 grid is 400 + 25 + 1 wide
    cfg = C.build({}, ["env.grid_size=20", "agent.buffer_size=1000"], agent="sb3_dqn")
    model = build_model(cfg, make_vec_env(cfg))
    first = next(m for m in model.q_net.q_net if hasattr(m, "weight"))
    assert first.weight.shape[1] == 426


def test_an_episodes_min_signal_counts_its_start_cell():
    from uavnav.baselines.sb3 import STATS_KEY, EpisodeStats
    from uavnav.env.uavnav_env import UAVNavEnv

    env = EpisodeStats(UAVNavEnv(start=(2, 2), max_steps=1))
    _, start = env.reset(seed=0)
    *_, info = env.step(3)  # left, where the signal is stronger
    assert info["signal"] > start["signal"]
    assert info[STATS_KEY]["min_signal"] == start["signal"]
