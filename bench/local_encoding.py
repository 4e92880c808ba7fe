"""The ``local`` encoding of one replay batch, as the agents encode it on every learn step.

    .venv/bin/python bench/local_encoding.py [--rounds 200] [--against REV]

A ``[5, 128, 97]`` batch (5 stacked seeds x 128 observations of the paper vector, collected by
random actions in the vector env) through the agents' ``local`` encoder
(``make_encoder("local", 15, 97)`` on the batch as ``[640, 97]``, CPU, one torch thread) and
through the env's ``local_features``; median us per batch over ``--rounds`` calls, the cases
called in turn after a warm-up. ``--against REV`` also times the encoder of
``src/uavnav/agents/encoders.py`` at git revision ``REV`` and checks that it gives the same
features.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from uavnav.agents.encoders import make_encoder
from uavnav.env import UAVNavVectorEnv, local_features


def observations(rows: int, seed: int = 0) -> np.ndarray:
    """``rows`` paper vectors visited by random actions in 16 sub-envs."""
    env = UAVNavVectorEnv(16)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    seen = [obs]
    while sum(len(o) for o in seen) < rows:
        obs, *_ = env.step(rng.integers(5, size=16))
        seen.append(obs)
    return np.concatenate(seen)[:rows]


def interleaved_us(fns: dict[str, Callable[[], object]], rounds: int) -> dict[str, float]:
    """Median us per call of each of ``fns``, called in turn (A B C A B C ...) after a warm-up,
    so that the machine's drift reaches all alike."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for i in range(rounds + 10):
        for name, fn in fns.items():
            start = time.perf_counter()
            fn()
            if i >= 10:
                times[name].append(time.perf_counter() - start)
    return {name: float(np.median(t)) * 1e6 for name, t in times.items()}


def encoder_at(rev: str):
    """The ``local`` encoder of ``src/uavnav/agents/encoders.py`` at git revision ``rev``."""
    text = subprocess.run(
        ["git", "show", f"{rev}:src/uavnav/agents/encoders.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    path = Path(tempfile.mkdtemp()) / "encoders_then.py"
    path.write_text(text, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("encoders_then", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_encoder("local", 15, 97)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=200)
    parser.add_argument("--against", metavar="REV", help="also time the encoder at this revision")
    args = parser.parse_args()
    torch.set_num_threads(1)
    batch = observations(5 * 128).reshape(5, 128, 97)
    flat = torch.from_numpy(batch.reshape(-1, 97))
    encoder, width = make_encoder("local", 15, 97)
    then = encoder_at(args.against) if args.against else None
    if then is not None and not torch.equal(then(flat), encoder(flat)):
        raise SystemExit(f"error: the encoder at {args.against} gives other features")
    fns = {"agents' encoder on [640, 97]": lambda: encoder(flat)}
    if then is not None:
        fns[f"at {args.against}"] = lambda: then(flat)
    fns["env's local_features on [5, 128, 97]"] = lambda: local_features(batch, 15, 47)
    for round_ in range(3):
        medians = interleaved_us(fns, args.rounds)
        print(f"round {round_ + 1}: " + "; ".join(f"{k} {v:.0f} us" for k, v in medians.items()))


if __name__ == "__main__":
    main()
