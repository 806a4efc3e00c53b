#!/usr/bin/env bash
# The ROS environment and the workspace overlay, then the command (ros2 run / ros2 launch / ...).
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
exec "$@"
