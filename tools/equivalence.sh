#!/usr/bin/env bash
# The learning core's equivalence check (docs/results/equivalence/): tuned DQN, tuned Improved
# Noisy DQN and the shipped Improved Noisy DQN on fresh seeds 200-204 x 5000 episodes, judged
# as the tuned preset judges (an evaluation every 250 episodes on 50 held-out maps of seed
# 10000), then compared with the committed runs by tools/equivalence_report.py.
# Rerunning continues an interrupted run (--resume) and skips finished ones.
# Usage: bash tools/equivalence.sh [AGENT ...]   (tuned_dqn tuned_improved shipped_improved)
#        bash tools/equivalence.sh same_seed     the same three on the committed runs' seed 100,
#   each cut after 60 s of training: the episodes before the two learners part, step for step
set -euo pipefail
cd "$(dirname "$0")/.."
out=docs/results/equivalence/runs
uavnav=${UAVNAV:-.venv/bin/uavnav}
common=(--seeds 200-204 --episodes 5000 --eval-every 250 --checkpoint-every 250
        --set train.eval_maps=50 --set train.eval_seed=10000 --no-progress --no-tensorboard)
train() {  # NAME, then the config options
  local name=$1; shift
  if [ -f "$out/$name/seed-204/summary.json" ] && [ -f "$out/$name/seed-200/summary.json" ]; then
    echo "$name: finished"; return
  fi
  if [ -d "$out/$name" ]; then
    "$uavnav" train --resume --out "$out/$name" --no-progress --no-tensorboard
  else
    "$uavnav" train "$@" "${common[@]}" --out "$out/$name"
  fi
}
same_seed() {  # NAME, then the config options: seed 100 of a 5000-episode run, cut after 60 s
  local name=$1; shift
  rm -rf "docs/results/equivalence/same-seed/$name"
  timeout 60 "$uavnav" train "$@" --seed 100 --episodes 5000 --no-progress --no-tensorboard \
    --out "docs/results/equivalence/same-seed/$name" || true
  rm -rf "docs/results/equivalence/same-seed/$name/checkpoints"
}
if [ "${1:-}" = same_seed ]; then
  same_seed tuned_dqn --config src/uavnav/configs/tuned/dqn.toml
  same_seed tuned_improved --config src/uavnav/configs/tuned/improved_noisy_dqn.toml
  same_seed shipped_improved --agent improved_noisy_dqn
  exit 0
fi
for name in "${@:-tuned_dqn tuned_improved shipped_improved}"; do
  for n in $name; do
    case "$n" in
      tuned_dqn) train tuned_dqn --config src/uavnav/configs/tuned/dqn.toml ;;
      tuned_improved) train tuned_improved --config src/uavnav/configs/tuned/improved_noisy_dqn.toml ;;
      shipped_improved) train shipped_improved --agent improved_noisy_dqn ;;
      *) echo "unknown agent $n (tuned_dqn, tuned_improved, shipped_improved)" >&2; exit 2 ;;
    esac
  done
done
