"""Typed, frozen, validated config; TOML files and --set overrides."""

import dataclasses

import pytest

from uavnav import config as C


def test_defaults_and_agent_specific_fields():
    cfg = C.build()
    assert cfg.agent.name == "improved_noisy_dqn" and cfg.env.n_random == 6
    assert cfg.total_steps == 5000 * 40
    assert C.build(agent="dqn").agent.exploration == "epsilon"


def test_overrides_are_read_as_toml():
    cfg = C.build(
        {},
        [
            "agent.lr=1e-3",
            "env.n_random=8",
            'agent.loss="huber"',
            "agent.loss_smoothing=1",
            "env.reward_weights=[0.2,0.1,0.1,0.1,0.1,0.3,0.1]",
        ],
    )
    assert cfg.agent.lr == 1e-3 and cfg.env.n_random == 8 and cfg.agent.loss == "huber"
    assert isinstance(cfg.agent.loss_smoothing, float)
    assert cfg.env.reward_weights[0] == 0.2
    assert C.build({}, ["agent.target_update=hard"]).agent.target_update == "hard"


def test_file_then_overrides_then_agent_flag(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('[agent]\nname = "noisy_dqn"\nlr = 0.001\n[train]\nepisodes = 7\n')
    cfg = C.build(C.load_toml(path), ["agent.lr=0.002"])
    assert (cfg.agent.name, cfg.agent.lr, cfg.train.episodes) == ("noisy_dqn", 0.002, 7)
    assert cfg.agent.noise_reset_every == 1  # NoisyNet's own default filled in
    assert C.build(C.load_toml(path), agent="dqn").agent.name == "dqn"


def test_resolved_config_round_trips_through_toml(tmp_path):
    import tomllib

    cfg = C.build({}, ["env.fixed_obstacles=[[3, 3], [4, 4]]", "env.n_random=2"], agent="dqn")
    assert C.build(tomllib.loads(C.to_toml(cfg))) == cfg


def test_configs_are_frozen():
    cfg = C.build()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.agent.lr = 1.0


@pytest.mark.parametrize(
    ("overrides", "error", "message"),
    [
        (["agent.lrr=1"], ValueError, "did you mean 'lr'"),
        (["agnt.lr=1"], ValueError, "did you mean 'agent'"),
        (["agent.name=dqnn"], ValueError, "did you mean 'dqn'"),
        (["agent.lr=-1"], ValueError, "agent.lr"),
        (["agent.lr=0"], ValueError, "agent.lr"),
        (["agent.gamma=1.5"], ValueError, "agent.gamma"),
        (["agent.batch_size=2.5"], TypeError, "agent.batch_size"),
        (["agent.batch_size=true"], TypeError, "agent.batch_size: expected an integer"),
        (["agent.lr=true"], TypeError, "agent.lr: expected a number"),
        (["agent.lr=inf"], ValueError, "agent.lr: must be finite"),
        (["agent.tau=nan"], ValueError, "agent.tau: must be finite"),
        (["agent.device=cpux"], ValueError, "agent.device"),
        (["agent.double=1"], TypeError, "agent.double"),
        (["agent.target_update=sooft"], ValueError, "agent.target_update"),
        (["agent.alpha_min=2"], ValueError, "agent.alpha_min"),
        (["agent.buffer_size=10"], ValueError, "agent.buffer_size"),
        (["agent.network=mlp", "agent.exploration=noise"], ValueError, "agent.exploration"),
        (["agent.warmup_steps=999999"], ValueError, "agent.warmup_steps"),
        (["train.episodes=1", "agent.warmup_steps=40"], ValueError, "agent.warmup_steps"),
        (["train.episodes=0"], ValueError, "train.episodes"),
        (["env.kappa=x"], TypeError, "env.kappa"),
        (["env.reward_weights=[0.5, 0.6, 0, 0, 0, 0, 0]"], ValueError, "sum to 1"),
        (["env.goal=[3, 0]"], ValueError, "env.goal"),
        (["env.grid_size=4"], ValueError, "env.grid_size"),
        (["lr=1"], ValueError, "section.field=value"),
        (["env.max_steps=20"], ValueError, "env.max_steps"),
        (["agent.fast_path=1"], TypeError, "agent.fast_path"),
    ],
)
def test_bad_values_name_the_field(overrides, error, message):
    with pytest.raises(error, match=message):
        C.build({}, overrides)


@pytest.mark.parametrize(
    "overrides",
    [
        ["agent.alpha_min=0.5", "agent.alpha_max=0.5"],
        ["agent.eps_start=0.1", "agent.eps_end=0.1"],
        ["agent.batch_size=64", "agent.buffer_size=64"],
        ["env.max_steps=28"],  # the shipped layout's shortest path
        ["train.episodes=1", "agent.warmup_steps=39"],  # T_total = 40
    ],
)
def test_values_on_a_limit_are_accepted(overrides):
    C.build({}, overrides)


def test_an_sb3_baselines_warmup_is_left_alone(capsys, monkeypatch):
    """SB3's learning rate has no warm-up: a short run does not clip it (nor say so)."""
    monkeypatch.setattr(C, "_WARNED", set())
    with pytest.raises(ValueError, match="agent.lr_schedule: sb3_ppo does not read this field"):
        C.build({}, ["agent.lr_schedule=warmup_cosine", "train.episodes=10"], agent="sb3_ppo")
    assert capsys.readouterr().err == ""


def test_toml_strings_are_escaped():
    import tomllib

    value = 'a "quoted" \\ path'
    assert tomllib.loads(f"v = {C.toml_value(value)}")["v"] == value


@pytest.mark.parametrize("data", [{"agent": "dqn"}, {"train": 3}, {"env": [["kappa", 0.5]]}])
def test_a_section_that_is_not_a_table_is_one_line_naming_it(data):
    (section,) = data  # e.g. `agent = "dqn"` at the top of a config file
    with pytest.raises(TypeError, match=f"^{section}: expected a table of fields"):
        C.build(data)


BIG = "9" * 400  # an integer beyond the largest float


@pytest.mark.parametrize(
    ("item", "message"),
    [
        (f"agent.lr={BIG}", "agent.lr: must be finite, got inf"),
        (f"agent.lr=-{BIG}", "agent.lr: must be finite, got -inf"),
        (f"sb3.ent_coef={BIG}", "sb3.ent_coef: must be finite, got inf"),
        (f"env.kappa={BIG}", "env.kappa: must be finite, got inf"),
        (f"env.reward_weights=[{BIG}, 0, 0, 0, 0, 0, 0]", "env.reward_weights: each weight must"),
    ],
)
def test_an_integer_too_large_for_a_float_names_the_field(item, message):
    with pytest.raises(ValueError) as error:
        C.build({}, [item])
    assert str(error.value).startswith(message)


def test_removed_speed_fields_are_accepted_and_ignored_with_one_note(tmp_path, capsys, monkeypatch):
    """Old configs and run folders hold ``agent.fast_path`` / ``agent.compile``: they build as
    without the field, with one line on stderr, once per field."""
    monkeypatch.setattr(C, "_NOTED", set())
    path = tmp_path / "old.toml"
    path.write_text('[agent]\nname = "improved_noisy_dqn"\nfast_path = true\ncompile = false\n')
    assert C.build(C.load_toml(path)) == C.build(agent="improved_noisy_dqn")
    assert C.build({}, ["agent.fast_path=false", "agent.compile=true"]) == C.build()
    notes = capsys.readouterr().err.splitlines()
    assert len(notes) == 2, notes
    assert notes[0].startswith("note: agent.fast_path is ignored") and "autograd" in notes[0]
    assert notes[1].startswith("note: agent.compile is ignored")
    assert not hasattr(C.build().agent, "fast_path") and "fast_path" not in C.to_toml(C.build())


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        C.load_toml(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[agent\nlr = 1")
    with pytest.raises(ValueError, match="malformed TOML"):
        C.load_toml(bad)


@pytest.mark.parametrize(
    ("item", "field"),
    [
        ("agent.learning_rate=1e-3", "lr"),
        ("agent.train_freq=4", "train_every"),
        ("agent.target_update_interval=500", "target_update_every"),
        ("agent.exploration_final_eps=0.1", "eps_end"),
        ("train.num_episodes=10", "episodes"),
    ],
)
def test_unknown_field_suggests_our_name_for_another_librarys(item, field):
    with pytest.raises(ValueError, match=f"did you mean '{field}'"):
        C.build(overrides=[item])
