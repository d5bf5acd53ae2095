#!/usr/bin/env bash
# Trains the shipped checkpoints (agents/checkpoints/) and the extra training seeds of the
# Lyapunov ablation. Two lanes run in parallel (two cores). Usage: bash tools/train_checkpoints.sh OUT
set -euo pipefail
out="${1:-runs}"
train() {  # algo scenario seed steps (a finished run is not repeated)
  [ -f "$out/$1-$2-s$3/policy.pt" ] && return 0
  python -m agents.train --algo "$1" --scenario "$2" --seed "$3" --total-steps "$4" \
    --out "$out/$1-$2-s$3" --no-progress > "$out/$1-$2-s$3.log" 2>&1
}
mkdir -p "$out"
lane1() {
  train dtppo gas_station 1 40000
  train dtppo gas_station 2 40000
  train dtppo gas_station 3 40000
  train drl gas_station 1 40000
  train dqn gas_station 1 40000
  train dtppo pathfinding 1 60000
  train drl pathfinding 1 60000
}
lane2() {
  train dtppo-noly gas_station 1 40000
  train dtppo-noly gas_station 2 40000
  train dtppo-noly gas_station 3 40000
  train ddqn gas_station 1 40000
  train dtppo-noly pathfinding 1 60000
  train dqn pathfinding 1 60000
  train ddqn pathfinding 1 60000
}
lane1 & lane2 & wait
