"""Experiments over run folders: statistics, reproduction, ablations, sweeps, tuning, the
reports and their figures (:mod:`.plots`).

May import ``api/`` and everything below it; never ``cli``.
"""
