#!/usr/bin/env bash
# The test command: installs what it needs (idempotent), builds the workspace, runs the whole suite.
# Extra arguments go to pytest (e.g. scripts/test.sh -k skin).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=bootstrap.sh
source "$ROOT/scripts/bootstrap.sh"
cd "$ROOT"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# The headless rerun render test needs Mesa's Vulkan driver (Debian packages); without it (not
# root, no apt) that one test skips and says why.
if ! dpkg -s mesa-vulkan-drivers libvulkan1 >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
  echo "[test] installing mesa-vulkan-drivers libvulkan1 for the headless viewer test"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq mesa-vulkan-drivers libvulkan1) >/dev/null 2>&1 \
    || echo "[test] could not install the Vulkan driver; the render test will skip"
fi
exec python -m pytest -q -p no:cacheprovider "$@" tests
