"""The numpy-batched vector env as a Stable-Baselines3 ``VecEnv``: :class:`UAVNavVecEnv`.

SB3 algorithms take their own ``VecEnv`` API, not Gymnasium's ``VectorEnv``, so
``PPO("MlpPolicy", gymnasium.make_vec("uavnav/UAVNav-v0", ...))`` fails; ``UAVNavVecEnv`` steps
:class:`~uavnav.env.vector.UAVNavVectorEnv` and speaks SB3's API: same-step autoreset with the
final observation in ``info["terminal_observation"]`` and ``info["TimeLimit.truncated"]``, one
info dict per sub-env, seeds and options applied at the next ``reset``. Its transitions are
those of SB3's ``DummyVecEnv`` over single ``UAVNavEnv`` s seeded alike.

The module imports without SB3; making a ``UAVNavVecEnv`` then fails with one line saying what
to install.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from uavnav.env.config import is_int
from uavnav.env.vector import UAVNavVectorEnv

try:
    from stable_baselines3.common.vec_env import VecEnv
except ImportError:  # the class below then refuses to be made, naming the install
    VecEnv = None

#: the vector env's attributes that hold one value per sub-env (``get_attr`` indexes them)
PER_SUB_ENV = (
    "random_obstacles",
    "shortest_path",
    "position",
    "occupancy",
    "signal_field",
    "np_random",
    "np_random_seed",
)
INSTALL = 'uavnav.env.sb3.UAVNavVecEnv needs Stable-Baselines3: pip install "uavnav[sb3]"'


def _sub_env_infos(info: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """The vector env's dict of arrays as ``n`` dicts of Python values, one per sub-env."""
    columns = {k: np.asarray(v).tolist() for k, v in info.items() if not k.startswith("_")}
    infos = [{k: column[i] for k, column in columns.items()} for i in range(n)]
    for sub in infos:
        if "position" in sub:
            sub["position"] = tuple(sub["position"])  # as the single env reports it
    return infos


if VecEnv is None:

    class UAVNavVecEnv:
        """Stable-Baselines3 is not installed: making one fails naming what to install."""

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            raise ImportError(INSTALL)

else:

    class UAVNavVecEnv(VecEnv):
        """``num_envs`` UAVNav-v0 envs as one SB3 ``VecEnv``, stepped as numpy arrays.

        ``UAVNavVecEnv(8, n_random=8)`` makes the vector env (every
        :class:`~uavnav.env.config.EnvConfig` field, or ``config=``, and ``draws``, as
        :class:`~uavnav.env.vector.UAVNavVectorEnv` takes them);
        ``UAVNavVecEnv(gymnasium.make_vec("uavnav/UAVNav-v0", num_envs=8,
        vectorization_mode="vector_entry_point"))`` adapts one made already, wrapped or not
        (``uavnav/UAVNav-local-v0`` gives the local observation,
        :class:`~uavnav.env.encodings.LocalVectorObservation`).

        ``seed(s)`` seeds sub-env ``i`` with ``s + i`` at the next ``reset`` (SB3's rule);
        ``set_options`` passes ``{"random_obstacles": ...}`` per sub-env. ``get_attr`` reads
        the (unwrapped) vector env's attributes (indexed per sub-env for :data:`PER_SUB_ENV`);
        ``env_method`` calls a method of the vector env once and repeats its result per
        index; ``set_attr`` sets one on the vector env, for every sub-env at once. No
        rendering: the vector env does not render.
        """

        def __init__(
            self,
            num_envs: int | UAVNavVectorEnv = 8,
            config=None,
            draws: str = "per_env",
            **env_kwargs: Any,
        ) -> None:
            if is_int(num_envs):
                venv = UAVNavVectorEnv(num_envs, config=config, draws=draws, **env_kwargs)
            else:
                venv = num_envs
                if not isinstance(getattr(venv, "unwrapped", None), UAVNavVectorEnv):
                    raise TypeError(
                        "num_envs: expected a number of envs or a UAVNavVectorEnv (wrapped or "
                        f"not), got {type(venv).__name__}"
                    )
                if config is not None or env_kwargs:
                    raise TypeError("pass either a UAVNavVectorEnv or env arguments, not both")
            self.venv = venv  # steps and resets, through its wrappers
            self.base = venv.unwrapped  # get_attr, which VecEnv.__init__ calls, reads it
            self._actions: np.ndarray | None = None
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

        @property
        def config(self):
            """The :class:`~uavnav.env.config.EnvConfig` of every sub-env."""
            return self.base.config

        def reset(self):
            n = self.num_envs
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
            options = None
            pinned = [o.get("random_obstacles") for o in self._options]
            unknown = sorted({k for o in self._options for k in o} - {"random_obstacles"})
            if unknown:
                raise ValueError(f"options: only random_obstacles is read, got {unknown}")
            if any(p is not None for p in pinned):
                options = {"random_obstacles": pinned}
            obs, info = self.venv.reset(seed=seeds, options=options)
            self.reset_infos = _sub_env_infos(info, n)
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions).reshape(self.num_envs)

        def step_wait(self):
            if self._actions is None:
                raise RuntimeError("step_wait() called without step_async(actions)")
            actions, self._actions = self._actions, None
            obs, reward, terminated, truncated, info = self.venv.step(actions)
            done = terminated | truncated
            infos = _sub_env_infos(info, self.num_envs)
            for i, sub in enumerate(infos):
                sub["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            if done.any():  # same-step autoreset, as SB3's VecEnvs do
                ids = np.flatnonzero(done)
                for i in ids:
                    infos[i]["terminal_observation"] = obs[i].copy()
                reset_obs, reset_info = self.venv.reset(options={"reset_mask": done})
                obs[ids] = reset_obs[ids]
                reset_infos = _sub_env_infos(reset_info, self.num_envs)
                for i in ids:
                    self.reset_infos[i] = reset_infos[i]
            return obs, reward.astype(np.float32), done, infos

        def close(self) -> None:
            self.venv.close()

        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            value = getattr(self.base, attr_name)
            ids = list(self._get_indices(indices))
            per_sub_env = (
                isinstance(value, (tuple, list, np.ndarray)) and len(value) == self.num_envs
            )
            if attr_name in PER_SUB_ENV and per_sub_env:
                return [value[i] for i in ids]
            return [value for _ in ids]

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
                raise ValueError(
                    f"set_attr({attr_name!r}): the sub-envs are one vector env; set it for all"
                )
            setattr(self.base, attr_name, value)

        def env_method(
            self, method_name: str, *method_args, indices=None, **method_kwargs
        ) -> list[Any]:
            result = getattr(self.base, method_name)(*method_args, **method_kwargs)
            return [result for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class: type, indices=None) -> list[bool]:
            return [False for _ in self._get_indices(indices)]

        def get_images(self) -> Sequence[np.ndarray | None]:
            return [None for _ in range(self.num_envs)]


__all__ = ["PER_SUB_ENV", "UAVNavVecEnv"]
