#!/usr/bin/env bash
# The experiments that follow the tuning study of record (docs/results/tuning/), each a
# reproduction into docs/results/: rerunning a step continues it (finished runs are skipped).
# Usage: bash tools/tuned_experiments.sh STEP [--workers N ...]   (extra options go to reproduce)
#   ablation-ours   our three additions removed from the shipped Improved agent, 5 seeds
#   ablation-tuned  the same three put back into the tuned Improved agent, 5 fresh seeds
#   defaults        every agent of the tuned preset at its defaults (docs/results/tuned/defaults)
#   paper-reward    the tuned configs on the paper's reward (docs/results/tuned/paper-reward)
#   shipped         the shipped Improved agent on the 20 test seeds (docs/results/tuned/shipped)
#   tuned           every agent at its tuned config, 20 test seeds (docs/results/tuned); run it
#                   after defaults, paper-reward and shipped, whose results its report compares
set -euo pipefail
cd "$(dirname "$0")/.."
step=${1:?usage: bash tools/tuned_experiments.sh STEP [reproduce options]}
shift
run() { .venv/bin/uavnav reproduce --no-progress "$@"; }
case "$step" in
  ablation-ours)
    run --preset ablation --agents improved,no_noisy_head,no_head_bias,learnt_sigma \
      --out docs/results/ablation-ours "$@" ;;
  ablation-tuned) run --preset ablation-tuned --out docs/results/ablation-tuned "$@" ;;
  defaults) run --preset tuned-defaults --out docs/results/tuned/defaults "$@" ;;
  paper-reward) run --preset tuned-paper-reward --out docs/results/tuned/paper-reward "$@" ;;
  shipped) run --preset tuned-shipped --out docs/results/tuned/shipped "$@" ;;
  tuned) run --preset tuned --out docs/results/tuned "$@" ;;
  *) echo "unknown step $step (ablation-ours, ablation-tuned, defaults, paper-reward, shipped, tuned)" >&2
     exit 2 ;;
esac
