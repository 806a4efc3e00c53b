#!/usr/bin/env bash
# The MuJoCo Warp backend on a GPU machine: its tests on the device, then the env throughput of
# both backends in one run (ratios, not absolute numbers, compare across machines).
#   benchmarks/warp_gpu.sh [cuda:0]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bootstrap.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
DEV="${1:-cuda:0}"
IHT_WARP_DEVICE="$DEV" python -m pytest -q tests/training/test_warp_backend.py
python benchmarks/training_env_throughput.py --backend cpu --envs 128 --steps 40 --capsules-only
python benchmarks/training_env_throughput.py --backend warp --warp-device "$DEV" --envs 1024 4096 --steps 40 --capsules-only
