#!/usr/bin/env bash
# The README's "Site walk-through" in one go, from the repository root:
#   bash examples/site/walkthrough.sh
# A secured Mosquitto for examples/site/fleet.toml, gastwin's master with its store, the two
# vda-5050-lib AGVs of the fleet file (each with its own account), an alarm raised by the
# station's SCADA account with mosquitto_pub, and the master's status read with mosquitto_sub.
# Needs mosquitto and mosquitto-clients, Node.js and the interop test's pinned library
# (npm ci --no-audit --no-fund --prefix tests/desim/fleet/interop).
# PORT (18830), OUT (runs/site), SPEED (simulated seconds per wall second, 30) and SLOTS (the
# master's horizon in minutes of simulated time, 20) may be set in the environment.
set -euo pipefail
PORT=${PORT:-18830}
OUT=${OUT:-runs/site}
SPEED=${SPEED:-30}
SLOTS=${SLOTS:-20}
PIDS=()
cleanup() {
    for pid in "${PIDS[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    wait 2>/dev/null || true
}
trap cleanup EXIT

# 1. the broker's files: password file, ACL, mosquitto.conf, each client's credentials (0600)
python -m desim.fleet acl --fleet examples/site/fleet.toml --port "$PORT" --out "$OUT" --force

# 2. the secured broker
mosquitto -c "$OUT/mosquitto.conf" >"$OUT/mosquitto.log" 2>&1 &
PIDS+=($!)
sleep 1

# 3. the master: the site's AGVs from the fleet file, its state in a store, the master's account
python -m desim.fleet master --broker "mqtt://127.0.0.1:$PORT" --credentials "$OUT" \
    --fleet examples/site/fleet.toml --scenario gas_station --policy greedy \
    --speed "$SPEED" --horizon-slots "$SLOTS" --store "$OUT/master.sqlite" --json -v \
    >"$OUT/summary.json" 2>"$OUT/master.log" &
MASTER=$!
PIDS+=("$MASTER")

# 4. two vda-5050-lib AGVs, each with its own account
node examples/site/agvs.mjs examples/site/agvs.json "$OUT" "$SPEED" >"$OUT/agvs.log" 2>&1 &
PIDS+=($!)
sleep 5

# 5. an alarm from the station's SCADA account (the options file keeps its password off ps)
XDG_CONFIG_HOME="$OUT/clients/scada.mosquitto" mosquitto_pub -q 1 -t gastwin/v1/alarm \
    -m '{"id": "scada-0001", "point": 3, "kind": "alarm"}'
echo "alarm scada-0001 raised"

# 6. the master's status (retained), read by the operator account
sleep 5
XDG_CONFIG_HOME="$OUT/clients/scada.mosquitto" mosquitto_sub -t gastwin/v1/status -C 1 -W 30

wait "$MASTER"
echo "the master's summary: $OUT/summary.json"
python -c "import json, sys; s = json.load(open(sys.argv[1])); print({k: s[k] for k in ('generated', 'completed', 'open', 'accounted', 'rejected')})" "$OUT/summary.json"
