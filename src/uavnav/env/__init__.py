"""The UAVNav environment: grid, layouts, signal model, reward terms, the Gymnasium env, its
numpy-batched vector env, the local observation's wrappers and the exact oracle (:mod:`.oracle`).

NumPy and Gymnasium only: imports nothing else of uavnav.
"""

from uavnav.env.config import EnvConfig
from uavnav.env.encodings import LocalObservation, LocalVectorObservation, local_features
from uavnav.env.layouts import PAPER_LAYOUT, default_layout, generate_layout
from uavnav.env.uavnav_env import UAVNavEnv
from uavnav.env.vector import UAVNavVectorEnv

ENV_ID = "uavnav/UAVNav-v0"

__all__ = [
    "ENV_ID",
    "PAPER_LAYOUT",
    "EnvConfig",
    "LocalObservation",
    "LocalVectorObservation",
    "UAVNavEnv",
    "UAVNavVectorEnv",
    "default_layout",
    "generate_layout",
    "local_features",
]
