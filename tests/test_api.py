"""The Python API: uavnav.train, uavnav.load_policy, uavnav.evaluate_policy (uavnav.api)."""

import dataclasses
import importlib.util
import json
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import uavnav
from uavnav import config as C
from uavnav.api import field_section, resolve_config
from uavnav.api.policies import Policy
from uavnav.training.evaluate import Evaluation, evaluate, held_out_maps, load_run_agent


def same(a, b):
    """Two evaluations agree (nan, the gap without a success, equals nan)."""
    return a.to_dict() == pytest.approx(b.to_dict(), nan_ok=True)


def test_import_uavnav_registers_the_envs_and_does_not_import_torch():
    code = (
        "import sys, gymnasium, uavnav\n"
        "assert 'uavnav/UAVNav-v0' in gymnasium.registry\n"
        "funcs = (uavnav.load_policy, uavnav.evaluate_policy, uavnav.export_policy)\n"
        "assert all(callable(f) for f in funcs)\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_uavnav_train_is_the_api_function():
    from uavnav.api import train as api_train

    assert uavnav.train is api_train and api_train.__module__ == "uavnav.api"


def test_field_keywords_go_to_their_sections():
    cfg = resolve_config(agent="dqn", fields={"lr": 1e-3, "episodes": 10, "n_random": 8})
    want = C.build({}, ["agent.lr=1e-3", "train.episodes=10", "env.n_random=8"], agent="dqn")
    assert cfg == want
    assert resolve_config(agent="dqn", fields={"env.n_random": 8}).env.n_random == 8


def test_a_config_is_a_runconfig_a_dict_or_a_toml_file(tmp_path):
    want = C.build({"agent": {"lr": 1e-3}, "train": {"episodes": 10}}, agent="dqn")
    path = tmp_path / "c.toml"
    path.write_text('[agent]\nname = "dqn"\nlr = 1e-3\n[train]\nepisodes = 10\n')
    assert resolve_config({"agent": {"name": "dqn", "lr": 1e-3}, "train": {"episodes": 10}}) == want
    assert resolve_config(path) == want and resolve_config(str(path)) == want
    assert resolve_config(want) is want
    assert resolve_config(want, fields={"lr": 2e-3}).agent.lr == 2e-3
    with pytest.raises(ValueError, match="differs from the RunConfig's agent.name 'dqn'"):
        resolve_config(want, agent="noisy_dqn")
    with pytest.raises(TypeError, match="config: expected a RunConfig"):
        resolve_config(42)


def test_a_preset_file_gives_its_run_tables_and_a_note(capsys):
    from uavnav.experiments.reproduce import PRESET_DIR

    cfg = resolve_config(PRESET_DIR / "smoke.toml", agent="dqn")
    assert cfg.train.eval_maps == 5 and cfg.agent.learning_starts == 32
    assert cfg.train.episodes == C.TrainConfig.episodes  # [reproduce] episodes = 30 is not read
    err = capsys.readouterr().err
    assert err.count("note:") == 1 and "ignores [reproduce]" in err and "uavnav reproduce" in err


@pytest.mark.parametrize(
    ("key", "message"),
    [
        ("learning_rate", "unknown config field 'learning_rate' (did you mean 'lr'?)"),
        ("episodez", "(did you mean 'episodes'?)"),
    ],
)
def test_an_unknown_field_is_one_error_naming_it(key, message, tmp_path):
    with pytest.raises(ValueError, match=re.escape(message)):
        uavnav.train(out=tmp_path, **{key: 1})
    assert not (tmp_path / "config.toml").exists()


def test_an_ambiguous_field_is_refused_naming_both_sections(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Other:
        lr: float = 0.1

    monkeypatch.setitem(C.SECTIONS, "other", Other)
    with pytest.raises(ValueError, match="lr: a field of agent and other; say which"):
        field_section("lr")


def test_train_writes_run_folders_and_returns_their_results(tmp_path):
    tiny = dict(episodes=2, eval_maps=2, learning_starts=16, batch_size=16)
    results = uavnav.train(agent="dqn", out=tmp_path, seeds=[0, 1], tensorboard=False, **tiny)
    assert [r.out for r in results] == [tmp_path / "seed-0", tmp_path / "seed-1"]
    assert all(r.episodes == 2 and isinstance(r.final_evaluation, Evaluation) for r in results)
    one = uavnav.train(agent="dqn", out=tmp_path / "one", seed=1, tensorboard=False, **tiny)
    assert one.out == tmp_path / "one" and (one.out / "summary.json").is_file()
    metrics = [(r.out / "metrics.csv").read_text().splitlines() for r in (results[1], one)]
    assert [line.rsplit(",", 1)[0] for line in metrics[0]] == [
        line.rsplit(",", 1)[0] for line in metrics[1]
    ]  # seed 1 of seeds=[0, 1] is the single run of seed 1 (but for wall_time)
    with pytest.raises(ValueError, match="already holds a run; pass --overwrite"):
        uavnav.train(agent="dqn", out=tmp_path / "one", tensorboard=False, **tiny)
    with pytest.raises(ValueError, match="out: name the run folder"):
        uavnav.train(agent="dqn", **tiny)


def test_load_policy_of_a_run_folder_is_its_agents_greedy_policy(trained_run):
    run = trained_run("dqn")
    policy = uavnav.load_policy(run)
    cfg, agent, path = load_run_agent(run)
    assert isinstance(policy, Policy) and policy.name == "dqn" and policy.config == cfg
    assert policy.source == path
    rng = np.random.default_rng(0)
    obs = rng.random((50, 97), dtype=np.float32)
    assert [policy(o) for o in obs] == [agent.greedy(o) for o in obs]


def test_load_policy_names_the_seed_folders_and_unknown_paths(trained_run, tmp_path):
    (tmp_path / "seed-0").mkdir()
    (tmp_path / "seed-0" / "config.toml").write_text("")
    with pytest.raises(ValueError, match="holds the runs seed-0; load one of them"):
        uavnav.load_policy(tmp_path)
    with pytest.raises(ValueError, match="not a run folder"):
        uavnav.load_policy(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="model.pt: not found"):
        uavnav.load_policy(tmp_path / "model.pt")
    (tmp_path / "junk.bin").write_bytes(b"junk")
    with pytest.raises(ValueError, match="not a policy file"):
        uavnav.load_policy(tmp_path / "junk.bin")
    with pytest.raises(ValueError, match="a training checkpoint"):
        uavnav.load_policy(trained_run("dqn") / "checkpoints" / "final.pt")


def test_evaluate_policy_scores_any_callable_against_the_oracle():
    hover = uavnav.evaluate_policy(lambda obs: 4, n_maps=3)
    assert hover.maps == 3 and hover.success_rate == 0.0 and hover.collision_rate == 0.0
    assert hover.mean_steps == 40.0
    env = C.build({}, ["env.n_random=8"]).env
    maps = held_out_maps(env, 3, 5, 0.99)
    want = evaluate(lambda obs: 1, env, maps)
    assert same(uavnav.evaluate_policy(lambda obs: np.int64(1), 3, 5, {"n_random": 8}), want)
    assert same(uavnav.evaluate_policy(lambda obs: np.array([1]), 3, 5, env), want)
    with pytest.raises(ValueError, match="did you mean 'n_random'"):
        uavnav.evaluate_policy(lambda obs: 4, 3, env_kwargs={"nrandom": 8})
    with pytest.raises(ValueError, match="n_maps: must be a positive integer"):
        uavnav.evaluate_policy(lambda obs: 4, 0)
    with pytest.raises(TypeError, match="policy: expected a callable"):
        uavnav.evaluate_policy("greedy")


def test_evaluate_policy_of_a_loaded_policy_uses_its_env(trained_run):
    run = trained_run("dqn")
    policy = uavnav.load_policy(run)
    final = json.loads((run / "summary.json").read_text())["final_evaluation"]
    final = {k: float("nan") if v is None else v for k, v in final.items()}  # JSON's null
    ev = uavnav.evaluate_policy(policy, n_maps=2)  # the run's final evaluation: 2 maps, seed 10000
    assert ev.to_dict() == pytest.approx(final, nan_ok=True)


def test_an_sb3_model_is_scored_and_its_file_loaded_with_its_algorithm(tmp_path):
    sb3 = pytest.importorskip("stable_baselines3")
    env = gym.make("uavnav/UAVNav-v0")
    for algorithm, kwargs in ((sb3.PPO, {"n_steps": 16, "batch_size": 16}), (sb3.DQN, {})):
        model = algorithm("MlpPolicy", env, seed=0, **kwargs)
        ev = uavnav.evaluate_policy(model, n_maps=2)
        model.save(tmp_path / "model.zip")
        policy = uavnav.load_policy(tmp_path / "model.zip")
        assert policy.name == algorithm.__name__ and policy.config is None
        assert same(uavnav.evaluate_policy(policy, n_maps=2), ev)
    with pytest.raises(ValueError, match="cannot be loaded as a PPO model"):
        uavnav.load_policy(tmp_path / "model.zip", algo="ppo")  # a DQN model


def test_load_policy_of_an_sb3_run_folder(trained_run):
    pytest.importorskip("stable_baselines3")
    run = trained_run("sb3_dqn")
    policy = uavnav.load_policy(run)
    assert policy.name == "sb3_dqn" and policy.source == run / "checkpoints" / "final.zip"
    obs = np.random.default_rng(0).random((20, 97), dtype=np.float32)
    want = [int(policy.model.predict(o, deterministic=True)[0]) for o in obs]
    assert [policy(o) for o in obs] == want


def test_the_examples_of_docs_api_md_run(tmp_path, monkeypatch, capsys):
    from pathlib import Path

    page = Path(__file__).resolve().parents[1] / "docs" / "api.md"
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), re.S)
    assert len(blocks) >= 4
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in blocks:
        if "stable_baselines3" in block and importlib.util.find_spec("stable_baselines3") is None:
            continue
        exec(compile(block, str(page), "exec"), namespace)
    out = capsys.readouterr().out
    assert "['seed-0', 'seed-1']" in out and out.rstrip().endswith("True True")
