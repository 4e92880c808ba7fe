#!/usr/bin/env bash
# The tuning study of record (docs/results/tuning/): every agent's study in turn, the same
# budget for each. Rerunning continues it; start it once per core to run studies side by side
# (workers share a study through its journal file). Usage: bash tools/tuning_study.sh [OUT]
set -uo pipefail
cd "$(dirname "$0")/.."
out=${1:-docs/results/tuning}
for agent in dqn improved_noisy_dqn double_dqn noisy_dqn sb3_ppo sb3_dqn sb3_qrdqn; do
  for attempt in 1 2 3; do  # a failed start (e.g. a locked storage) is tried again
    .venv/bin/uavnav tune --agent "$agent" --trials 24 --episodes 5000 --seeds 0,1 \
      --out "$out" --no-progress && break
    sleep 60
  done
done
