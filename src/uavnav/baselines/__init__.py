"""External baselines trained on UAVNav-v0 into ordinary run folders: Stable-Baselines3's PPO
and DQN and sb3-contrib's QR-DQN (:mod:`uavnav.baselines.sb3`; ``pip install "uavnav[sb3]"``).

May import ``training/``, ``agents/``, ``env/``, ``config`` and ``files``; never ``api``,
``experiments`` or ``cli``.
"""
