#!/usr/bin/env bash
# The tuning study of protocol v2 (docs/tuning.md, "Protocol v2"): every agent's study in turn,
# the same budget for each: trial 0 the shipped defaults, tuning seeds 0-2, the search stopped
# by the expected best's gain (< 0.02 over the last doubling) or at 32 trials, its top 3
# re-scored on validation seeds 10-12. Rerunning continues it; start it once per core to run
# trials side by side (workers share a study through its journal file).
# Usage: bash tools/tuning_study_v2.sh [OUT]   (default docs/results/tuning-v2)
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-docs/results/tuning-v2}
for agent in dqn improved_noisy_dqn double_dqn noisy_dqn sb3_ppo sb3_dqn sb3_qrdqn; do
  for attempt in 1 2 3; do  # a failed start (e.g. a locked storage) is tried again
    .venv/bin/uavnav tune --agent "$agent" --max-trials 32 --min-gain 0.02 --min-trials 16 \
      --episodes 5000 --seeds 0,1,2 --validation-seeds 10,11,12 --pruner none \
      --out "$out" --no-progress && break
    sleep 60
  done
done
