"""uavnav export: one self-contained policy file that uavnav.load_policy reads without the run
folder (uavnav.api.policies)."""

import shutil

import numpy as np
import pytest
import torch

import uavnav
from uavnav.api.policies import EXPORT_FORMAT
from uavnav.cli import main
from uavnav.env.uavnav_env import UAVNavEnv


def observations(n=100, seed=0):
    """``n`` observations an episode visits (random actions over several maps), then random
    vectors: states the policy meets, and states that spread its Q-values."""
    env, rng = UAVNavEnv(), np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    seen = []
    while len(seen) < n // 2:
        seen.append(obs)
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            obs, _ = env.reset()
    return np.concatenate([np.stack(seen), rng.random((n - len(seen), 97), dtype=np.float32)])


@pytest.mark.parametrize("agent", ["dqn", "improved_noisy_dqn"])
def test_the_exported_file_acts_as_the_run_without_the_run_folder(agent, trained_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(trained_run(agent), run)
    original = uavnav.load_policy(run)
    obs = observations()
    actions = [original(o) for o in obs]
    with torch.no_grad():
        network = original.model.online.member(0).eval()
        q_values = network(torch.from_numpy(obs)).numpy()
    assert main(["export", str(run), "--out", str(tmp_path / "model.pt")]) == 0
    shutil.rmtree(run)
    loaded = uavnav.load_policy(tmp_path / "model.pt")
    assert [loaded(o) for o in obs] == actions
    with torch.no_grad():
        np.testing.assert_allclose(loaded.model(torch.from_numpy(obs)).numpy(), q_values, 1e-6)
    assert loaded.config == original.config and loaded.name == agent
    state = torch.load(tmp_path / "model.pt", weights_only=True)
    assert state["format"] == EXPORT_FORMAT and state["uavnav_version"] == uavnav.__version__
    assert state["config"] == original.config.to_dict()


def test_the_export_loads_without_touching_the_global_rng(trained_run, tmp_path):
    path = uavnav.export_policy(trained_run("dqn"), tmp_path / "model.pt")
    torch.manual_seed(3)
    want = torch.rand(3)
    torch.manual_seed(3)
    uavnav.load_policy(path)
    assert torch.equal(torch.rand(3), want)


def test_an_sb3_run_exports_its_model_file(trained_run, tmp_path):
    pytest.importorskip("stable_baselines3")
    run = trained_run("sb3_dqn")
    out = uavnav.export_policy(run, tmp_path / "model.zip")
    assert out.read_bytes() == (run / "checkpoints" / "final.zip").read_bytes()
    obs = observations(30)
    original, loaded = uavnav.load_policy(run), uavnav.load_policy(out)
    assert [loaded(o) for o in obs] == [original(o) for o in obs]
    with pytest.raises(ValueError, match="give a .zip path"):
        uavnav.export_policy(run, tmp_path / "model.pt")


def test_a_wrong_suffix_or_an_unfinished_run_is_one_line(trained_run, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(trained_run("dqn"), run)
    assert main(["export", str(run), "--out", str(tmp_path / "model.zip")]) == 2
    assert "give a .pt path" in capsys.readouterr().err
    (run / "checkpoints" / "final.pt").rename(run / "checkpoints" / "episode_000003.pt")
    assert main(["export", str(run), "--out", str(tmp_path / "model.pt")]) == 2
    err = capsys.readouterr().err
    assert "(the run is unfinished); its latest checkpoint is episode_000003.pt" in err
    assert len(err.strip().splitlines()) == 1
    ckpt = run / "checkpoints" / "episode_000003.pt"
    argv = ["export", str(run), "--checkpoint", str(ckpt), "--out", str(tmp_path / "m.pt")]
    assert main(argv) == 0
