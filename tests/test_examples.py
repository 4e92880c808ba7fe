"""Every script in examples/ runs to the end on a budget of seconds and prints its score."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: script -> (the packages it needs, the start of the line it prints)
SCRIPTS = {
    "sb3_vs_oracle.py": (
        ["stable_baselines3"],
        "SB3 DQN after 300 steps, 3 held-out maps: success",
    ),
    "custom_agent.py": ([], "tabular Q-learning after 300 steps"),
    "vector_env_sb3.py": (["stable_baselines3"], "SB3 PPO on 8 vectorised envs after"),
    "load_trained_policy.py": ([], "loaded dqn.pt (dqn), 3 held-out maps: success"),
}


def test_every_example_is_tested():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(SCRIPTS)


@pytest.mark.parametrize("script", list(SCRIPTS))
def test_the_example_runs_on_a_tiny_budget(script, tmp_path):
    needs, line = SCRIPTS[script]
    for package in needs:
        pytest.importorskip(package)
    env = {**os.environ, "UAVNAV_EXAMPLE_STEPS": "300", "UAVNAV_EXAMPLE_MAPS": "3"}
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / script)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,  # an example writes nothing where it is run
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert any(out.startswith(line) for out in proc.stdout.splitlines()), proc.stdout
    assert "return gap to the oracle" in proc.stdout
    assert "Traceback" not in proc.stderr and not list(tmp_path.iterdir())
