#!/usr/bin/env bash
# Copy each agent's best.toml from the tuning study of record into the packaged tuned configs
# (src/uavnav/configs/tuned/AGENT.toml, read by the tuned presets), once its study is complete.
# Usage: bash tools/tuned_configs.sh [STUDY_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
study=${1:-docs/results/tuning}
for agent in dqn double_dqn noisy_dqn improved_noisy_dqn sb3_ppo sb3_dqn sb3_qrdqn; do
  best="$study/$agent/best.toml"
  if [[ ! -f $best ]] || ! grep -q "^# The best of 24 trials" "$best"; then
    echo "skipped $agent: no best.toml of a 24-trial study in $study/$agent" >&2
    continue
  fi
  cp "$best" "src/uavnav/configs/tuned/$agent.toml"
  echo "src/uavnav/configs/tuned/$agent.toml <- $best"
done
