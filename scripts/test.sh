#!/usr/bin/env bash
# The test command: installs what it needs (idempotent), builds the workspace, runs the whole suite.
# Extra arguments go to pytest (e.g. scripts/test.sh -k skin).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export HOME_FOR_TESTS="${HOME_FOR_TESTS:-$(mktemp -d)}"
exec python -m pytest -q -p no:cacheprovider "$@" tests
