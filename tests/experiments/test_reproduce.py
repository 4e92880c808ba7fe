"""uavnav reproduce: presets, the run plan, skipping finished runs (docs/reproducing.md;
issue 4)."""

import json
import re
import time

import pytest

from uavnav import config as C
from uavnav.experiments.reproduce import load_preset, plan_jobs, preset_names, reproduce, run_dir

TINY = dict(seeds=[0, 1], episodes=4, agents=["dqn", "improved_noisy_dqn"])


def test_bundled_presets():
    assert {"paper", "quick", "smoke"} <= set(preset_names())
    paper = load_preset("paper")
    assert paper.agents == C.PAPER_AGENTS and paper.seeds == (0, 1, 2, 3, 4)
    assert paper.episodes == 5000
    quick = load_preset("quick")
    assert len(quick.seeds) == 3 and quick.episodes >= 1000
    smoke = load_preset("smoke")
    assert len(smoke.seeds) == 2 and smoke.episodes <= 60
    # each agent keeps its own defaults (docs/agents.md, "Each agent's defaults") under the
    # preset's shared settings
    assert smoke.config("dqn").agent.exploration == "epsilon"
    assert smoke.config("improved_noisy_dqn").agent.target_update == "soft"
    assert smoke.config("dqn").train.episodes == smoke.episodes


def test_tuned_presets_judge_every_agent_on_seeds_and_maps_no_trial_saw():
    """Preset tuned: every agent at its packaged tuned config, on seeds other than the tuning
    seeds and on the held-out maps the studies did not score on; tuned-paper-reward the same
    configs with the paper's reward."""
    from uavnav.experiments.presets import PRESET_DIR
    from uavnav.experiments.tune import TUNING_EVAL_SEED

    tuned, paper = load_preset("tuned"), load_preset("tuned-paper-reward")
    assert tuned.agents == C.AGENT_NAMES and tuple(tuned.seeds) == tuple(range(100, 120))
    assert tuned.episodes == 5000
    for agent in C.AGENT_NAMES:
        path = PRESET_DIR / "tuned" / f"{agent}.toml"
        tuning_seeds = re.search(r"seeds \[([\d, ]+)\]", path.read_text()).group(1)
        assert not set(tuned.seeds) & {int(s) for s in tuning_seeds.split(",")}, agent
        best = C.build(C.load_toml(path))
        for preset in (tuned, paper):
            cfg = preset.config(agent)
            assert cfg.agent == best.agent and cfg.sb3 == best.sb3, agent
            assert cfg.train.eval_seed != TUNING_EVAL_SEED
    assert set(paper.seeds) <= set(tuned.seeds) and paper.agents == tuned.agents
    env = paper.config("dqn").env
    assert env.r_progress == 0.0 and env.step_cost == 0.0
    assert tuned.config("dqn").env == C.build({}).env  # the shipped env


def test_reproduce_help_lists_the_bundled_presets(capsys):
    from uavnav.cli import main

    with pytest.raises(SystemExit):
        main(["reproduce", "--help"])
    text = " ".join(capsys.readouterr().out.split()).replace("- ", "-")
    assert "quick" in preset_names()
    for name in preset_names():
        assert name in text, name


def test_every_bundled_preset_resolves_every_group():
    for name in preset_names():
        preset = load_preset(name)  # checks every group's config
        assert preset.groups and preset.episodes >= 1, name


def test_preset_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match="no such preset"):
        load_preset("papr")
    bad = tmp_path / "bad.toml"
    bad.write_text('[reproduce]\nagents = ["dqn", "ddqn"]\nseeds = [0]\nepisodes = 3\n')
    with pytest.raises(ValueError, match="unknown agent 'ddqn'"):
        load_preset(str(bad))
    bad.write_text("[reproduce]\nseeds = [0, 0]\n")
    with pytest.raises(ValueError, match="distinct"):
        load_preset(str(bad))
    bad.write_text("[train]\nepisodes = 3\n")
    with pytest.raises(ValueError, match=r"\[reproduce\]"):
        load_preset(str(bad))


def test_plan_keeps_workers_busy_and_runs_slow_agents_first(tmp_path):
    preset = load_preset("smoke", seeds=[0, 1, 2, 3])
    jobs = plan_jobs(tmp_path, preset, workers=8)
    # longest first: Improved, NoisyNet, Double, DQN (each agent's chunks together)
    order = list(dict.fromkeys(job.agent for job in jobs))
    assert order == ["improved_noisy_dqn", "noisy_dqn", "double_dqn", "dqn"]
    per_agent = {}
    for job in jobs:
        per_agent.setdefault(job.agent, []).extend(job.seeds)
    assert all(sorted(s) == [0, 1, 2, 3] for s in per_agent.values())
    assert len(jobs) == 8  # 4 agents x 2 chunks for 8 workers
    assert len(plan_jobs(tmp_path, preset, workers=2)) == 4  # one batched job per agent


def test_rerun_skips_finished_runs_and_redoes_unfinished(tmp_path):
    preset = load_preset("smoke", **TINY)
    reproduce(tmp_path, preset, workers=2, command="test", progress=False, report=False)
    runs = [run_dir(tmp_path, a, s) for a in preset.agents for s in preset.seeds]
    assert all((r / "summary.json").is_file() for r in runs)
    stamps = {r: (r / "summary.json").stat().st_mtime_ns for r in runs}
    unfinished = runs[0]
    (unfinished / "summary.json").unlink()  # as if killed before the end
    meta = json.loads((tmp_path / "reproduce.json").read_text())
    reproduce(tmp_path, preset, workers=2, command="test", progress=False, report=False)
    for r in runs[1:]:
        assert (r / "summary.json").stat().st_mtime_ns == stamps[r]  # not recomputed
    assert (unfinished / "summary.json").is_file()
    rows = (unfinished / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + preset.episodes  # started again, not appended to
    again = json.loads((tmp_path / "reproduce.json").read_text())
    assert again["started"] == meta["started"] and again["wall_time_s"] > meta["wall_time_s"]


def test_an_interrupted_reproduction_keeps_its_wall_time(tmp_path, monkeypatch):
    """Ctrl-C (or a session's end) mid-run still adds that invocation's time to
    reproduce.json, so a reproduction finished over several invocations reports all of them."""
    import uavnav.experiments.reproduce as R

    def interrupted(*args, **kwargs):
        time.sleep(0.2)
        raise KeyboardInterrupt

    monkeypatch.setattr(R, "drive", interrupted)
    preset = load_preset("smoke", seeds=[0], episodes=2, agents=["dqn"])
    with pytest.raises(KeyboardInterrupt):
        reproduce(tmp_path, preset, workers=1, progress=False, report=False)
    meta = json.loads((tmp_path / "reproduce.json").read_text())
    assert meta["finished"] is None and meta["wall_time_s"] >= 0.2
    with pytest.raises(KeyboardInterrupt):
        reproduce(tmp_path, preset, workers=1, progress=False, report=False)
    again = json.loads((tmp_path / "reproduce.json").read_text())
    assert again["wall_time_s"] >= meta["wall_time_s"] + 0.2


def test_a_finished_run_made_with_other_settings_is_refused(tmp_path):
    """Rerunning skips finished runs only when they are this plan's runs: other settings (an
    override, more episodes) name the run and the first field that differs."""
    preset = load_preset("smoke", seeds=[0], episodes=2, agents=["dqn"])
    reproduce(tmp_path, preset, workers=1, progress=False, report=False)
    with pytest.raises(ValueError, match=r"seed-0: was run with agent\.lr = 0\.0003.*0\.002"):
        plan_jobs(tmp_path, preset, workers=1, overrides=["agent.lr=0.002"])
    longer = load_preset("smoke", seeds=[0], episodes=3, agents=["dqn"])
    with pytest.raises(ValueError, match=r"train\.episodes = 2, this plan has 3"):
        plan_jobs(tmp_path, longer, workers=1)
    assert plan_jobs(tmp_path, preset, workers=1) == []  # the same plan: nothing to do


def test_a_folder_of_another_preset_is_refused(tmp_path):
    reproduce(
        tmp_path,
        load_preset("smoke", seeds=[0], episodes=2, agents=["dqn"]),
        workers=1,
        progress=False,
        report=False,
    )
    with pytest.raises(ValueError, match="preset 'smoke'"):
        reproduce(
            tmp_path,
            load_preset("quick", seeds=[0], episodes=2, agents=["dqn"]),
            workers=1,
            progress=False,
            report=False,
        )


def test_smoke_preset_end_to_end_through_the_cli(tmp_path, capsys):
    from uavnav.cli import main
    from uavnav.experiments.report.figures import FIGURES

    out = tmp_path / "smoke"
    assert (
        main(
            ["reproduce", "--preset", "smoke", "--out", str(out), "--workers", "2", "--no-progress"]
        )
        == 0
    )
    assert "report:" in capsys.readouterr().out
    text = (out / "report.md").read_text()
    for section in ("Claims", "Fig. 1", "Fig. 2", "Fig. 3", "Fig. 4"):
        assert section in text
    assert text.count("reproduced") + text.count("inconclusive") >= 4
    for name in FIGURES.values():
        assert (out / "figures" / name).read_bytes()[:4] == b"\x89PNG"
    before = (out / "report.md").read_text()
    (out / "report.md").unlink()
    assert main(["plot", str(out)]) == 0  # rebuilt from the run folders alone
    assert (out / "report.md").read_text() == before
    assert main(["plot", str(tmp_path)]) == 2


def test_preset_takes_a_config_file_per_agent(tmp_path):
    """reproduce.configs: each agent's runs take the [agent]/[sb3] tables of its file (a tuning
    study's best.toml), under --set and the group's own settings."""
    (tmp_path / "dqn.toml").write_text('[agent]\nname = "dqn"\nlr = 0.00123\ngamma = 0.95\n')
    (tmp_path / "ppo.toml").write_text('[agent]\nname = "sb3_ppo"\n[sb3]\nn_steps = 64\n')
    preset = tmp_path / "tuned.toml"
    preset.write_text(
        "[reproduce]\nagents = ['dqn', 'double_dqn', 'sb3_ppo']\nseeds = [100]\nepisodes = 10\n"
        "configs = { dqn = 'dqn.toml', sb3_ppo = 'ppo.toml' }\n"
    )
    p = load_preset(str(preset))
    dqn = p.config("dqn")
    assert (dqn.agent.lr, dqn.agent.gamma) == (0.00123, 0.95)
    assert p.config("double_dqn").agent.lr == C.build(agent="double_dqn").agent.lr
    assert p.config("sb3_ppo").sb3.n_steps == 64
    assert p.config("dqn", ["agent.lr=0.5"]).agent.lr == 0.5  # --set still wins


@pytest.mark.parametrize(
    ("configs", "file", "message"),
    [
        ("{ dqm = 'c.toml' }", "[agent]\nlr = 0.1\n", "did you mean 'dqn'"),
        ("{ dqn = 'c.toml' }", "[env]\nkappa = 0.5\n", "only [agent] and [sb3] tables"),
        ("{ dqn = 'c.toml' }", '[agent]\nname = "double_dqn"\n', "a config of 'double_dqn'"),
        ("{ dqn = 'missing.toml' }", "", "not found"),
        ("{ dqn = 'c.toml' }", '[agent]\nlr = "fast"\n', "agent.lr"),
    ],
)
def test_bad_per_agent_config_is_one_line(tmp_path, configs, file, message):
    (tmp_path / "c.toml").write_text(file)
    preset = tmp_path / "p.toml"
    preset.write_text(
        f"[reproduce]\nagents = ['dqn']\nseeds = [0]\nepisodes = 10\nconfigs = {configs}\n"
    )
    with pytest.raises((ValueError, TypeError), match=re.escape(message)):
        load_preset(str(preset))


def test_about_is_one_line_recorded_with_the_plan(tmp_path):
    preset = tmp_path / "p.toml"
    preset.write_text("[reproduce]\nagents = ['dqn']\nseeds = [0]\nepisodes = 3\nabout = 5\n")
    with pytest.raises(ValueError, match="reproduce.about must be a line of text"):
        load_preset(str(preset))
    preset.write_text(
        "[reproduce]\nagents = ['dqn']\nseeds = [0]\nepisodes = 3\n"
        "about = ' the agents at their defaults '\n"
        "[train]\neval_every = 0\neval_maps = 2\ncheckpoint_every = 0\n"
        "[agent]\nlearning_starts = 16\nbatch_size = 16\n"
    )
    p = load_preset(str(preset))
    assert p.about == "the agents at their defaults"
    reproduce(tmp_path / "out", p, workers=1, progress=False, report=False)
    meta = json.loads((tmp_path / "out" / "reproduce.json").read_text())
    assert meta["about"] == "the agents at their defaults"


def _finished_run(folder, preset, group, seed, *sets):
    """A finished run of ``group`` made by hand: the config.toml the plan checks (with
    ``sets`` on top) and a summary.json."""
    run = run_dir(folder, group, seed)
    run.mkdir(parents=True)
    cfg = C.build(preset.config(group).to_dict(), [f"train.seed={seed}", *sets])
    (run / "config.toml").write_text(C.to_toml(cfg))
    (run / "summary.json").write_text("{}")
    return run


def test_a_preset_without_seeds_or_episodes_runs_seed_0_for_5000_episodes(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[reproduce]\nagents = ['dqn']\n")
    preset = load_preset(str(path))
    assert (preset.seeds, preset.episodes) == ((0,), 5000)


def test_agent_overrides_reach_every_group_of_the_agent_over_its_config_file(tmp_path):
    (tmp_path / "dqn.toml").write_text("[agent]\nlr = 0.00123\ngamma = 0.95\n")
    path = tmp_path / "p.toml"
    path.write_text(
        "[reproduce]\nseeds = [0]\nepisodes = 3\nconfigs = { dqn = 'dqn.toml' }\n"
        '[agent_overrides.dqn]\nlr = 0.005\n[variants.a]\nagent = "dqn"\n'
        '[variants.b]\nagent = "dqn"\nset = ["agent.gamma=0.9"]\n'
    )
    preset = load_preset(str(path))
    a, b = preset.config("a").agent, preset.config("b").agent
    assert (a.lr, a.gamma) == (0.005, 0.95)
    assert (b.lr, b.gamma) == (0.005, 0.9)


def test_plan_shares_the_workers_among_the_unfinished_groups_only(tmp_path):
    preset = load_preset("smoke", seeds=[0, 1], agents=["dqn", "double_dqn"])
    # 3 workers over 2 groups: each group's seeds in 2 chunks (rounded up)
    assert sorted((j.group, j.seeds) for j in plan_jobs(tmp_path, preset, workers=3)) == [
        ("double_dqn", (0,)),
        ("double_dqn", (1,)),
        ("dqn", (0,)),
        ("dqn", (1,)),
    ]
    for seed in preset.seeds:
        _finished_run(tmp_path, preset, "dqn", seed)
    # dqn is done: both workers go to double_dqn
    jobs = plan_jobs(tmp_path, preset, workers=2)
    assert [(j.group, j.seeds) for j in jobs] == [("double_dqn", (0,)), ("double_dqn", (1,))]


def test_the_baselines_count_as_the_slowest_agents(tmp_path):
    """An agent without a measured cost (an SB3 baseline) starts first."""
    path = tmp_path / "p.toml"
    path.write_text("[reproduce]\nagents = ['dqn', 'sb3_dqn']\nseeds = [0]\nepisodes = 3\n")
    jobs = plan_jobs(tmp_path / "out", load_preset(str(path)), workers=1)
    assert [j.agent for j in jobs] == ["sb3_dqn", "dqn"]


def test_a_resumable_run_made_with_other_settings_is_refused(tmp_path):
    preset = load_preset("smoke", seeds=[0], episodes=2, agents=["dqn"])
    run = _finished_run(tmp_path, preset, "dqn", 0, "agent.lr=0.002")
    (run / "summary.json").unlink()
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "resume.pt").write_bytes(b"x")
    with pytest.raises(ValueError, match=r"seed-0: was run with agent\.lr = 0\.002"):
        plan_jobs(tmp_path, preset, workers=1)


def test_an_interrupted_run_goes_on_from_its_resume_checkpoint(tmp_path):
    """A resume job keeps the rows before the resume point (not recomputed) and trains the
    rest."""
    from uavnav.api.runs import train_runs
    from uavnav.experiments.reproduce import _run_job

    path = tmp_path / "p.toml"
    path.write_text(
        "[reproduce]\nagents = ['dqn']\nseeds = [0]\nepisodes = 4\n"
        "[train]\neval_every = 3\neval_maps = 2\ncheckpoint_every = 2\n"
        "[agent]\nlearning_starts = 16\nbatch_size = 16\nbuffer_size = 1000\n"
    )
    preset, out = load_preset(str(path)), tmp_path / "out"
    run = run_dir(out, "dqn", 0)

    def stop_at_3(seed, episode, env_steps, evaluation):
        if episode == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cfg = C.build(preset.config("dqn").to_dict(), ["train.seed=0"])
        train_runs(cfg, [0], [run], progress=False, tensorboard=False, on_evaluation=stop_at_3)
    before = (run / "metrics.csv").read_text().splitlines()
    (job,) = plan_jobs(out, preset, workers=1)
    assert job.resume and job.seeds == (0,)
    _run_job(job)
    rows = (run / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 4 and (run / "summary.json").is_file()
    assert rows[:3] == before[:3]  # episodes 1 and 2, wall times and all: kept


def test_reproduce_json_is_replaced_whole_never_rewritten_in_place(tmp_path, monkeypatch):
    """A reader that opened reproduce.json while the runs went on still reads that whole
    version after the last write (each write replaces the file)."""
    import uavnav.experiments.reproduce as R

    opened = []
    monkeypatch.setattr(R, "drive", lambda *a: opened.append(open(tmp_path / "reproduce.json")))
    preset = load_preset("smoke", seeds=[0], episodes=2, agents=["dqn"])
    reproduce(tmp_path, preset, workers=1, progress=False, report=False)
    with opened[0] as fh:
        during = json.loads(fh.read())
    assert during["finished"] is None
    assert json.loads((tmp_path / "reproduce.json").read_text())["finished"] is not None


def test_a_group_run_with_other_settings_is_refused(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text(
        '[reproduce]\nseeds = [0]\nepisodes = 2\n[variants.a]\nagent = "dqn"\n'
        'set = ["agent.lr=0.002"]\n'
    )
    group = {"agent": "dqn", "set": ["agent.lr=0.001"], "removes": None}
    (tmp_path / "reproduce.json").write_text(json.dumps({"preset": "p", "groups": {"a": group}}))
    message = r"group a was run as dqn with settings \['agent.lr=0.001'\], not dqn with"
    with pytest.raises(ValueError, match=message):
        reproduce(tmp_path, load_preset(str(path)), workers=1, progress=False, report=False)


def test_the_backend_is_closed_when_the_plan_is_refused(tmp_path):
    class Backend:
        name, slots, closed = "test", 1, 0

        def close(self):
            self.closed += 1

    preset = load_preset("smoke", seeds=[0, 1], episodes=2, agents=["dqn"])
    _finished_run(tmp_path, preset, "dqn", 0, "agent.lr=0.002")
    backend = Backend()
    with pytest.raises(ValueError, match="was run with agent.lr"):
        reproduce(tmp_path, preset, progress=False, report=False, backend=backend)
    assert backend.closed == 1


def test_the_progress_line_names_the_runs_under_way(tmp_path):
    from uavnav.experiments.reproduce import _Progress

    runs = [run_dir(tmp_path, "dqn", s) for s in (0, 1, 2)]
    for run, rows in zip(runs, (0, 2, 4), strict=True):
        run.mkdir(parents=True)
        if rows:
            (run / "metrics.csv").write_text("episode\n" + "".join(f"{i}\n" for i in range(rows)))
    (runs[2] / "summary.json").write_text("{}")
    lines = []
    _Progress(runs, 4, False, lines.append, "reproduce")()
    assert lines == ["runs done 1/3; dqn/seed-1:2"]
