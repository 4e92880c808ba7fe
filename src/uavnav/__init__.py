"""uavnav: UAV trajectory optimisation via Improved Noisy Deep Q-Network.

``import uavnav`` registers the Gymnasium environments ``uavnav/UAVNav-v0`` (the shipped task),
``uavnav/UAVNav-paper-v0`` (the paper's reward), ``uavnav/UAVNav-grid-v0`` (the grid
observation) and ``uavnav/UAVNav-local-v0`` (the local observation, for any library's MLP).
The Python API (docs/api.md) is ``uavnav.train``, ``uavnav.load_policy``,
``uavnav.evaluate_policy`` and ``uavnav.export_policy``, imported on first use so that
``import uavnav`` stays light.
"""

import gymnasium

from uavnav._version import __version__
from uavnav.env import ENV_ID, EnvConfig, UAVNavEnv, oracle

#: the registered ids and their keyword arguments (docs/environment.md, "Versions")
ENV_IDS = {
    ENV_ID: {},
    # the paper's own reward: no progress shaping and no step cost
    "uavnav/UAVNav-paper-v0": {"r_progress": 0.0, "step_cost": 0.0},
    # the grid observation: occupancy image, position and signal
    "uavnav/UAVNav-grid-v0": {"obs_mode": "grid"},
    # the local observation: the env wrapped in uavnav.env.LocalObservation
    "uavnav/UAVNav-local-v0": {},
}
#: the ids whose entry points wrap the env (the others make UAVNavEnv, UAVNavVectorEnv)
_ENTRY_POINTS = {
    "uavnav/UAVNav-local-v0": (
        "uavnav.env.encodings:make_local_env",
        "uavnav.env.encodings:make_local_vector_env",
    )
}

for _id, _kwargs in ENV_IDS.items():
    if _id not in gymnasium.registry:
        _entry, _vector_entry = _ENTRY_POINTS.get(
            _id, ("uavnav.env.uavnav_env:UAVNavEnv", "uavnav.env.vector:UAVNavVectorEnv")
        )
        gymnasium.register(
            id=_id, entry_point=_entry, vector_entry_point=_vector_entry, kwargs=_kwargs
        )

#: the API functions, imported from uavnav.api on first use
_API = ("evaluate_policy", "export_policy", "load_policy", "train")


def __getattr__(name: str):
    if name in _API:
        from uavnav import api  # on first use: ``import uavnav`` stays light (no torch)

        return getattr(api, name)
    raise AttributeError(f"module 'uavnav' has no attribute {name!r}")


__all__ = [
    "ENV_ID",
    "ENV_IDS",
    "EnvConfig",
    "UAVNavEnv",
    "__version__",
    "evaluate_policy",
    "export_policy",
    "load_policy",
    "oracle",
    "train",
]
