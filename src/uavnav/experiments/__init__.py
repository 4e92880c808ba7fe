"""Experiments over run folders: statistics, reproduction, ablations, sweeps."""
