"""uavnav: UAV trajectory optimisation via Improved Noisy Deep Q-Network.

``import uavnav`` registers the Gymnasium environment ``uavnav/UAVNav-v0``.
"""

import gymnasium

from uavnav.env import ENV_ID, EnvConfig, UAVNavEnv

__version__ = "0.1.0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="uavnav.env.uavnav_env:UAVNavEnv",
        vector_entry_point="uavnav.env.vector:UAVNavVectorEnv",
    )

__all__ = ["ENV_ID", "EnvConfig", "UAVNavEnv", "__version__"]
