#!/usr/bin/env bash
# The node-graph benchmark in one command:  bash scripts/bench_graph.sh [bench options]
# Runs `adl-slew bench`: ADL at plant EI x 0.6-1.4, three seeds each, in lockstep (the
# reference) and in real time idle, with one core kept busy and with 5 % DAQ loss, then the
# transport floor (bare rclpy relays, same run); every run printed with the load average.
# Each run takes ~15-60 s, the whole set 30-60 min on this 2-core machine; try
# `--scales 1.0 --seeds 1` first. Every real-time figure depends on the load.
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
exec "$VENV/bin/adl-slew" bench "$@"
