"""Bad input never ends in a traceback (issue 6): one line naming the problem, exit code 2 on
the command line, ValueError/TypeError with the same message from the Python API."""

import pickle
import re

import gymnasium as gym
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uavnav import config as C
from uavnav.cli import main
from uavnav.files import load_checkpoint

# (argv, text the one-line error must contain)
CLI_CASES = [
    (["train", "--out", "x", "--set", "agent.lr=-1"], "agent.lr"),
    (["train", "--out", "x", "--set", "agent.lr=abc"], "agent.lr"),
    (["train", "--out", "x", "--set", "agent.gamma=1.01"], "agent.gamma"),
    (["train", "--out", "x", "--set", "agent.batch_size=0"], "agent.batch_size"),
    (["train", "--out", "x", "--set", "agent.buffer_size=3"], "agent.buffer_size"),
    (["train", "--out", "x", "--set", "agent.tau=2"], "agent.tau"),
    (["train", "--out", "x", "--set", "agent.noise_reset_every=0"], "agent.noise_reset_every"),
    (["train", "--out", "x", "--set", "agent.sigma0=-0.5"], "agent.sigma0"),
    (["train", "--out", "x", "--set", "agent.encoding=pixels"], "agent.encoding"),
    (["train", "--out", "x", "--set", "agent.loss=l1"], "agent.loss"),
    (["train", "--out", "x", "--set", "agent.lr_schedule=step"], "agent.lr_schedule"),
    (
        ["train", "--out", "x", "--set", "agent.eps_end=0.9", "--set", "agent.eps_start=0.5"],
        "agent.eps_end",
    ),
    (["train", "--out", "x", "--set", "agent.loss_smoothing=0"], "agent.loss_smoothing"),
    (["train", "--out", "x", "--set", "agent.gama=0.9"], "did you mean 'gamma'"),
    (["train", "--out", "x", "--set", "trian.episodes=3"], "did you mean 'train'"),
    (["train", "--out", "x", "--set", "agent.name=rainbow"], "agent.name"),
    (["train", "--out", "x", "--set", "train.eval_maps=0"], "train.eval_maps"),
    (["train", "--out", "x", "--set", "train.seed=-1"], "train.seed"),
    (["train", "--out", "x", "--set", "env.n_random=-1"], "env.n_random"),
    (["train", "--out", "x", "--set", "env.n_random=400"], "env.n_random"),
    (["train", "--out", "x", "--set", "env.max_steps=10"], "env.max_steps"),
    (["train", "--out", "x", "--set", "env.kappa=0"], "env.kappa"),
    (["train", "--out", "x", "--set", "env.beta=-1"], "env.beta"),
    (["train", "--out", "x", "--set", "env.d_min=0"], "env.d_min"),
    (["train", "--out", "x", "--set", "env.sigma_min=1"], "env.sigma_min"),
    (["train", "--out", "x", "--set", "env.grid_size=9"], "env.grid_size"),
    (["train", "--out", "x", "--set", "env.goal=[3, 5]"], "inside a fixed obstacle"),
    (["train", "--out", "x", "--set", "env.start=[20, 0]"], "env.start"),
    (["train", "--out", "x", "--set", "env.goal=[0, 0]"], "env.goal"),
    (["train", "--out", "x", "--set", "env.reward_weights=[1, 1, 0, 0, 0, 0, 0]"], "sum to 1"),
    (
        ["train", "--out", "x", "--set", "env.reward_weights=[-0.5, 1.5, 0, 0, 0, 0, 0]"],
        "env.reward_weights",
    ),
    (["train", "--out", "x", "--set", "env.obs_mode=image"], "env.obs_mode"),
    (["train", "--out", "x", "--set", "env.fixed_obstacles=[[0, 0]]"], "inside a fixed obstacle"),
    (["train", "--out", "x", "--set", "env.fixed_obstacles=[[3, 3], [3, 3]]"], "twice"),
    (
        ["train", "--out", "x", "--set", "env.require_shortest_path=maybe"],
        "env.require_shortest_path",
    ),
    (["train", "--out", "x", "--config", "no/such/file.toml"], "not found"),
    (["train", "--out", "x", "--seeds", "a,b"], "--seeds"),
    (["evaluate", "no/such/run"], "not a run folder"),
    (["evaluate", ".", "--maps", "0"], "--maps"),
    (["reproduce", "--preset", "fast", "--out", "x"], "no such preset"),
    (["reproduce", "--preset", "smoke", "--out", "x", "--workers", "0"], "--workers"),
    (["reproduce", "--preset", "smoke", "--out", "x", "--agents", "dqn,ppo"], "unknown agent"),
    (["reproduce", "--preset", "smoke", "--out", "x", "--episodes", "0"], "--episodes"),
    (["reproduce", "--preset", "smoke", "--out", "x", "--set", "agent.lr=0"], "agent.lr"),
    (["plot", "no/such/folder"], "not a reproduction folder"),
    (["map", "--set", "env.kappa=1.5"], "env.kappa"),
]


@pytest.mark.parametrize(
    ("argv", "message"), CLI_CASES, ids=[str(i) for i in range(len(CLI_CASES))]
)
def test_cli_bad_input_is_one_clear_line(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "x" / "metrics.csv").exists()  # nothing started


def test_malformed_config_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[agent]\nlr = = 3\n")
    assert main(["train", "--out", str(tmp_path / "r"), "--config", str(bad)]) == 2
    assert "malformed TOML" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"n_random": 2.5}, TypeError, "env.n_random"),
        ({"kappa": "high"}, TypeError, "env.kappa"),
        ({"obs_mode": "rgb"}, ValueError, "env.obs_mode"),
        ({"reward_weights": [0.5, 0.5]}, ValueError, "env.reward_weights"),
        ({"start": [1]}, TypeError, "env.start"),
        ({"grid_size": 3}, ValueError, "env.grid_size"),
    ],
)
def test_env_api_errors_name_the_field(kwargs, error, message):
    import uavnav  # noqa: F401

    with pytest.raises(error, match=message):
        gym.make("uavnav/UAVNav-v0", **kwargs)


class _Payload:
    """Unpickling this would run code: ``__reduce__`` asks for a function call."""

    def __reduce__(self):
        return (exec, ("import pathlib; pathlib.Path('PWNED').write_text('x')",))


def test_checkpoint_that_would_run_code_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "evil.pt"
    with open(path, "wb") as fh:
        torch.save({"agent": _Payload()}, fh, pickle_module=pickle)
    with pytest.raises(ValueError, match="evil.pt"):
        load_checkpoint(path)
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("content", [b"", b"\x00" * 10, b"PK\x03\x04garbage", b"random bytes"])
def test_truncated_or_random_checkpoint_is_one_line(tmp_path, content):
    good = tmp_path / "good.pt"
    torch.save({"agent": {"x": torch.zeros(100)}}, good)
    path = tmp_path / "bad.pt"
    path.write_bytes(
        good.read_bytes()[: len(good.read_bytes()) // 2] if content == b"" else content
    )
    with pytest.raises(ValueError) as info:
        load_checkpoint(path)
    assert "bad.pt" in str(info.value) and "\n" not in str(info.value)


KEYS = {
    "agent.lr": st.one_of(st.floats(allow_nan=True), st.integers(), st.text(max_size=4)),
    "agent.batch_size": st.one_of(st.integers(-5, 300), st.floats(), st.booleans()),
    "agent.gamma": st.one_of(st.floats(-1, 2), st.text(max_size=3)),
    "agent.target_update": st.sampled_from(["hard", "soft", "x", "", "HARD"]),
    "env.n_random": st.one_of(st.integers(-3, 300), st.floats()),
    "env.kappa": st.one_of(st.floats(-1, 2), st.floats(allow_nan=True), st.none()),
    "env.max_steps": st.integers(-5, 80),
    "env.obs_mode": st.sampled_from(["paper", "grid", "pixels", 3]),
    "train.episodes": st.one_of(st.integers(-2, 10**6), st.floats()),
}


@settings(max_examples=150, deadline=None)
@given(
    st.dictionaries(st.sampled_from(sorted(KEYS)), st.none(), max_size=4).flatmap(
        lambda keys: st.fixed_dictionaries({k: KEYS[k] for k in keys})
    )
)
def test_generated_configs_validate_or_fail_with_a_validation_error(values):
    data: dict = {}
    for key, value in values.items():
        section, name = key.split(".")
        if value is not None:
            data.setdefault(section, {})[name] = value
    try:
        C.build(data)
    except (ValueError, TypeError) as exc:  # anything else fails the test
        assert re.search(r"\b(env|agent|train)\.\w+", str(exc)), str(exc)  # names the field


def test_checkpoint_errors_say_what_the_file_is_without_internal_text(tmp_path):
    good = tmp_path / "good.pt"
    torch.save({"agent": {"x": torch.zeros(100)}}, good)
    cases = {
        "metrics.csv": (b"episode,return\n1,2.0\n", "not a checkpoint"),
        "cut.pt": (good.read_bytes()[:200], "damaged or cut off"),
    }
    for name, (content, message) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError) as info:
            load_checkpoint(tmp_path / name)
        text = str(info.value)
        assert message in text and name in text
        for internal in ("pop from empty list", "Pytorch", "central directory", "Weights only"):
            assert internal not in text
    evil = tmp_path / "evil.pt"
    torch.save({"agent": _Payload()}, evil, pickle_module=pickle)
    with pytest.raises(ValueError, match="does not unpickle"):
        load_checkpoint(evil)
