#!/usr/bin/env bash
# Copy each agent's best.toml from a tuning study into the packaged tuned configs
# (src/uavnav/configs/tuned/AGENT.toml, read by the tuned presets), once its study is complete:
# its search stopped (the header does not say "so far") and, under protocol v2, its top trials
# re-scored on the validation seeds (a "chosen of the top" line); version 1's studies ran 24.
# Usage: bash tools/tuned_configs.sh [STUDY_DIR]   (default docs/results/tuning)
set -euo pipefail
cd "$(dirname "$0")/.."
study=${1:-docs/results/tuning}
complete() {
  ! head -n 1 "$1" | grep -q "so far" &&
    { grep -q "^# chosen of the top" "$1" || head -n 1 "$1" | grep -q "^# The best of 24 trials"; }
}
for agent in dqn double_dqn noisy_dqn improved_noisy_dqn sb3_ppo sb3_dqn sb3_qrdqn; do
  best="$study/$agent/best.toml"
  if [[ ! -f $best ]] || ! complete "$best"; then
    echo "skipped $agent: no best.toml of a finished study in $study/$agent" >&2
    continue
  fi
  cp "$best" "src/uavnav/configs/tuned/$agent.toml"
  echo "src/uavnav/configs/tuned/$agent.toml <- $best"
done
