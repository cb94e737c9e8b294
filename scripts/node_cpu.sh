#!/usr/bin/env bash
# CPU of each node process during one maneuver: % of one core, from /proc/<pid>/stat
# (utime + stime) over WINDOW seconds starting DELAY seconds after the bringup starts
# (after the nodes' start-up, inside the maneuver).
#   bash scripts/node_cpu.sh [DELAY=6] [WINDOW=3] [adl-slew bringup options...]
# Default: real-time ADL. Needs the venv of `bash scripts/run` (.venv).
set -euo pipefail
cd "$(dirname "$0")/.."
delay=${1:-6}
window=${2:-3}
shift 2 || true
[ $# -gt 0 ] || set -- --controller adl --mode realtime
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( $$ % 100 + 1 ))}
export AMENT_PREFIX_PATH="$(pwd)/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
nodes="plant_sim sensor_publisher etfe_estimator adl_controller recorder"
ticks=$(getconf CLK_TCK)
snapshot() {
  for n in $nodes; do
    pid=$(pgrep -f "adl_slew.nodes.$n --ros-args" | head -1 || true)
    [ -n "$pid" ] && awk -v n="$n" '{print n, $14 + $15}' "/proc/$pid/stat" || echo "$n -"
  done
}
.venv/bin/adl-slew bringup "$@" > /dev/null &
bringup=$!
sleep "$delay"
snapshot > "${TMPDIR:-/tmp}/node_cpu.$$.a"
sleep "$window"
snapshot > "${TMPDIR:-/tmp}/node_cpu.$$.b"
wait "$bringup" || echo "bringup exited with status $?"
paste "${TMPDIR:-/tmp}/node_cpu.$$.a" "${TMPDIR:-/tmp}/node_cpu.$$.b" | awk -v w="$window" -v t="$ticks" '
  $2 != "-" && $4 != "-" { p = 100 * ($4 - $2) / t / w; s += p; printf "%s %.0f%%  ", $1, p }
  END { printf "total %.0f%% of one core (over %s s)\n", s, w }'
rm -f "${TMPDIR:-/tmp}/node_cpu.$$.a" "${TMPDIR:-/tmp}/node_cpu.$$.b"
