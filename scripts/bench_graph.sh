#!/usr/bin/env bash
# The node-graph benchmark in one command:  bash scripts/bench_graph.sh [--runs N]
# Runs `adl-slew bench --compare --floor` (real time and lockstep with EventsExecutor and the
# contract's QoS, then SingleThreadedExecutor and the 1 kHz QoS variants), printing the
# figures with the machine load and the transport floor (bare rclpy relays, same run).
# About 2 min on an idle 2-core machine for --runs 1; give it an idle machine, every figure
# depends on the load. Extra arguments go to the bench.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${ADL_SLEW_VENV:-.venv}
if [ ! -x "$VENV/bin/adl-slew" ]; then
  echo "bench_graph.sh: no $VENV/bin/adl-slew; run 'bash scripts/run test' once first" >&2
  exit 2
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( $$ % 100 + 1 ))}
AMENT_PREFIX_PATH="$(cd "$VENV" && pwd)${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export AMENT_PREFIX_PATH
exec "$VENV/bin/adl-slew" bench --compare --floor "$@"
