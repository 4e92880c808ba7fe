"""Training runs: the one training loop (:mod:`.loop`, S seeds stacked; one seed is a stack of
one), the run folder it writes (:mod:`.runfolder`), held-out evaluation (:mod:`.evaluate`) and
the entry point for every agent (:mod:`.runs`).

May import ``agents/``, ``env/``, ``config`` and the shared file helpers (``files``, ``oracle``);
never ``cli``, ``experiments``, ``baselines`` or ``api`` (the one exception: :mod:`.runs` hands
the Stable-Baselines3 agents, an optional dependency, to ``baselines.sb3``).
"""
