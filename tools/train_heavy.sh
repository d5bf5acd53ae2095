#!/usr/bin/env bash
# Trains the heavy-regime checkpoints of the set-based DTPPO (agents/checkpoints/*_heavy.pt)
# and the training seeds of its Lyapunov ablation. Usage:
#   bash tools/train_heavy.sh OUT [SCENARIO ...] [-- SEEDS]
# e.g. bash tools/train_heavy.sh runs/heavy gas_station_heavy pathfinding_heavy -- 1 2 3
#
# Per scenario S and training seed k (a finished step is not repeated; each step's log and
# time are in OUT):
#   1. imit-a: imitation of the `nearest` rule (2 DAgger rounds of 12 episodes, T = 200);
#   2. imit-b: DAgger from imit-a with the twin look-ahead teacher (agents.lookahead over
#      `nearest`: top 2 actions, 3 sampled 10-min futures; 1 round of 8 episodes, T = 200,
#      the student acting at half of the decisions);
#   3. dtppo (Lyapunov reward) and dtppo-noly (cost reward): PPO fine-tuning from imit-b,
#      twin-assisted, per-episode task rate, service times and fleet size drawn from
#      agents.variants.HEAVY_RANGE, rewards scaled by the running return std;
#   4. seed 1 only: drl (PPO on the physical plant, cost reward, from imit-b), and DQN and
#      Double DQN on the slot network (the paper's DRL and DDQN baselines).
set -euo pipefail
out="${1:?usage: bash tools/train_heavy.sh OUT [SCENARIO ...] [-- SEEDS]}"
shift
scenarios=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do scenarios+=("$1"); shift; done
[ "${1:-}" = "--" ] && shift
seeds=("$@")
[ ${#scenarios[@]} -gt 0 ] || scenarios=(gas_station_heavy pathfinding_heavy)
[ ${#seeds[@]} -gt 0 ] || seeds=(1)
ppo_steps="${PPO_STEPS:-8192}"
mkdir -p "$out"

step() {  # name command...: run once, log to OUT/name.log, record the wall time
  local name="$1"; shift
  [ -f "$out/$name.done" ] && return 0
  local t0=$SECONDS
  "$@" > "$out/$name.log" 2>&1
  echo "$((SECONDS - t0))" > "$out/$name.done"
}

for s in "${scenarios[@]}"; do
  for k in "${seeds[@]}"; do
    step "imit-a-$s-s$k" python -m agents.imitation --scenario "$s" --seed "$k" \
      --teacher nearest --episodes 12 --rounds 2 --workers 2 --out "$out/imit-a-$s-s$k"
    step "imit-b-$s-s$k" python -m agents.imitation --scenario "$s" --seed "$k" \
      --teacher lookahead --teacher-base nearest --episodes 8 --rounds 1 --workers 2 \
      --init "$out/imit-a-$s-s$k/policy.pt" --out "$out/imit-b-$s-s$k"
    algos=(dtppo dtppo-noly)
    [ "$k" = 1 ] && algos+=(drl)
    for algo in "${algos[@]}"; do
      step "$algo-$s-s$k" python -m agents.train --algo "$algo" --scenario "$s" --seed "$k" \
        --net set --init "$out/imit-b-$s-s$k/policy.pt" --randomise --reward-norm \
        --critic-warmup 2 --lr-actor 1e-4 --total-steps "$ppo_steps" --workers 2 \
        --out "$out/$algo-$s-s$k" --no-progress
    done
    if [ "$k" = 1 ]; then
      for algo in dqn ddqn; do
        step "$algo-$s-s$k" python -m agents.train --algo "$algo" --scenario "$s" --seed 1 \
          --total-steps 40000 --out "$out/$algo-$s-s1" --no-progress
      done
    fi
  done
done
