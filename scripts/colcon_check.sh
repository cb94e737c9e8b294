#!/usr/bin/env bash
# Build adl_slew with colcon (from PyPI) as a ROS install would, out of tree, and check that
# the installed executables and the ament index entry exist and that each node starts and
# stops cleanly on SIGINT.  Usage: bash scripts/colcon_check.sh VENV_DIR OUT_DIR
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=$(cd "$1" && pwd)
OUT=$2
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}
if ! "$VENV/bin/python" -c 'import colcon_core' 2>/dev/null; then
  "$VENV/bin/python" -m pip install --quiet colcon-common-extensions colcon-ros
fi
"$VENV/bin/colcon" --log-base "$OUT/log" build --build-base "$OUT/build" \
  --install-base "$OUT/install" --base-paths . --event-handlers console_cohesion- >/dev/null
PREFIX="$OUT/install/adl_slew"
test -f "$PREFIX/share/ament_index/resource_index/packages/adl_slew"
test -f "$PREFIX/share/adl_slew/package.xml"
test -f "$PREFIX/share/adl_slew/config/table1.yaml"
test -f "$PREFIX/share/adl_slew/launch/testbed.launch.py"
echo "colcon: ament index entry, package.xml, config and launch file installed"
set +u
# shellcheck disable=SC1091
. "$OUT/install/setup.bash"
set -u
for exe in plant_sim sensor_publisher etfe_estimator adl_controller recorder; do
  path="$PREFIX/lib/adl_slew/$exe"
  test -x "$path"
  log="$OUT/$exe.log"
  setsid "$path" --ros-args --params-file "$PREFIX/share/adl_slew/config/table1.yaml" \
    --params-file "$PREFIX/share/adl_slew/config/testbed.yaml" -p "output_path:=$OUT/check.mcap" \
    >"$log" 2>&1 &
  pid=$!
  # Started = the node has joined the ROS graph (a condition with a deadline, not a sleep).
  if ! "$VENV/bin/python" - "$exe" <<'PY'
import sys
import time

import rclpy

rclpy.init()
node = rclpy.create_node('colcon_check_probe')
deadline = time.monotonic() + 60.0
try:
    while time.monotonic() < deadline:
        if sys.argv[1] in node.get_node_names():
            sys.exit(0)
        time.sleep(0.2)
    sys.exit(1)
finally:
    node.destroy_node()
    rclpy.try_shutdown()
PY
  then
    echo "colcon: $exe did not join the ROS graph within 60 s:"; cat "$log"
    kill -KILL -- "-$pid" 2>/dev/null || true; exit 1
  fi
  kill -INT -- "-$pid" 2>/dev/null || true
  for _ in $(seq 150); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
  if kill -0 "$pid" 2>/dev/null; then
    kill -KILL -- "-$pid" 2>/dev/null || true
    echo "colcon: $exe did not stop on SIGINT within 15 s"; cat "$log"; exit 1
  fi
  echo "colcon: lib/adl_slew/$exe starts and stops"
done
