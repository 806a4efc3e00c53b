#!/usr/bin/env bash
# Idempotent set-up: project-local venv with the pinned requirements, then the colcon workspace.
# Sourced by scripts/demo.sh and scripts/test.sh; safe to run any number of times.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST   # DDS discovery never leaves this machine
PY="${PYTHON:-python3}"

if [ ! -x "$VENV/bin/python" ]; then
  echo "[bootstrap] creating $VENV"
  "$PY" -m venv "$VENV"
fi
stamp="$VENV/.requirements.sha256"
want="$(sha256sum "$ROOT/requirements.txt" | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[bootstrap] installing requirements.txt into $VENV (about 2 minutes the first time)"
  "$VENV/bin/pip" install -q -r "$ROOT/requirements.txt" 2>&1 | grep -v "is ignored: it is neither a file nor a directory" || true
  "$VENV/bin/python" -c "import rclpy, mujoco, torch, can, serial, rerun" \
    || { echo "[bootstrap] requirements did not install; see the pip output above" >&2; exit 1; }
  echo "$want" > "$stamp"
fi
# The ROS-free core, importable from the venv without sourcing the workspace (training, tests).
if ! "$VENV/bin/python" -c "import tactile_iht" 2>/dev/null; then
  "$VENV/bin/pip" install -q --no-deps --no-build-isolation -e "$ROOT/ros2_ws/src/tactile_iht" 2>&1 \
    | grep -v "is ignored: it is neither a file nor a directory" || true
fi
# colcon build of the workspace (about 10 s); executables land in install/<pkg>/lib/<pkg>/.
(
  cd "$ROOT/ros2_ws"
  mkdir -p log
  "$VENV/bin/colcon" --log-base log build --symlink-install --event-handlers console_cohesion- summary- \
    > "$ROOT/ros2_ws/log/last_build.txt" 2>&1 \
    || { cat "$ROOT/ros2_ws/log/last_build.txt" >&2; echo "[bootstrap] colcon build failed" >&2; exit 1; }
)
# The workspace environment, exactly as a ROS user gets it (ament index, PYTHONPATH, PATH).
set +u
# shellcheck disable=SC1091
source "$ROOT/ros2_ws/install/setup.bash"
set -u
export PATH="$VENV/bin:$PATH"
export PYTHONUNBUFFERED=1
