#!/usr/bin/env bash
# The main job: installs what it needs (idempotent), builds the workspace, then runs the simulated
# graph (sim_node, policy_node with the shipped S3-Axis policy, recorder, viewer) for one 20 s
# episode on embedded defaults, headless, and prints the object's displacement and the paper's
# metrics. Outputs (bag, viewer.rrd, plots, summary.json, logs) go under runs/sim_graph/<time>/.
# Extra arguments go to the supervisor (e.g. --object hammer --tilt 15 --mode raw; --help).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
exec python -m iht_bringup.sim_graph --record --viewer "$@"
