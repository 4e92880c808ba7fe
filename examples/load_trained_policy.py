"""Train a small DQN run with ``uavnav.train``, export its greedy policy to one file, delete the
run folder, then load the file with ``uavnav.load_policy`` and score it against the oracle.

    python examples/load_trained_policy.py

UAVNAV_EXAMPLE_STEPS sets the training budget in env steps (default 100,000, i.e. 2,500
episodes of at most 40 steps: a few minutes), UAVNAV_EXAMPLE_MAPS the held-out maps (default
50). Everything is written to a temporary folder.
"""

import os
import shutil
import sys
import tempfile
from pathlib import Path

import uavnav

STEPS = int(os.environ.get("UAVNAV_EXAMPLE_STEPS", 100_000))
MAPS = int(os.environ.get("UAVNAV_EXAMPLE_MAPS", 50))


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "dqn-run"
        episodes = max(2, STEPS // 40)
        result = uavnav.train(
            agent="dqn",
            out=run,
            episodes=episodes,  # train.episodes
            eval_maps=MAPS,  # train.eval_maps: the held-out maps of the run's own evaluations
            progress=sys.stderr.isatty(),
        )
        print(
            f"trained dqn for {result.episodes:,} episodes: held-out success "
            f"{result.final_evaluation.success_rate:.0%}"
        )
        model = uavnav.export_policy(run, Path(tmp) / "dqn.pt")
        shutil.rmtree(run)  # the exported file stands alone
        policy = uavnav.load_policy(model)
        ev = uavnav.evaluate_policy(policy, n_maps=MAPS)
        print(
            f"loaded {model.name} ({policy.name}), {ev.maps} held-out maps: success "
            f"{ev.success_rate:.0%}, collisions {ev.collision_rate:.0%}, "
            f"mean steps {ev.mean_steps:.1f}, return gap to the oracle {ev.return_gap:.2f}"
        )


if __name__ == "__main__":
    main()
