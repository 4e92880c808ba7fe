"""Training runs: the one training loop (:mod:`.loop`, S seeds stacked; one seed is a stack of
one), the run folder it writes (:mod:`.runfolder`) and held-out evaluation (:mod:`.evaluate`).

May import ``agents/``, ``env/``, ``config`` and ``files``; never ``baselines``, ``api``,
``experiments`` or ``cli`` (the entry point that also trains the baselines is
:mod:`uavnav.api.runs`).
"""
