# Tactile in-hand translation on ROS 2 Jazzy: the colcon workspace built on the official image.
#   docker build -f docker/Dockerfile -t tactile-iht:jazzy .        (from the repository root)
#   docker compose -f docker/compose.yaml run --rm sim               (the sim graph, one episode)
# ROS itself (rclpy, common_interfaces, launch, launch_ros, ros2 CLI, rosbag2) comes from apt;
# the Python dependencies come from requirements.txt with the same pins as the pip-wheel set-up
# (its ros-jazzy-* wheel lines and colcon lines are dropped: apt provides those here).
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
ENV DEBIAN_FRONTEND=noninteractive \
    PIP_BREAK_SYSTEM_PACKAGES=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-pip \
        ros-jazzy-rosbag2-storage-mcap \
        can-utils iproute2 \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /ws
COPY requirements.txt /tmp/requirements.txt
# torch==2.13.0 from the CPU index (the default index would pull a multi-GB CUDA build).
RUN grep -vE '^(ros-jazzy-|colcon)' /tmp/requirements.txt > /tmp/requirements.docker.txt \
    && python3 -m pip install --extra-index-url https://download.pytorch.org/whl/cpu \
        -r /tmp/requirements.docker.txt \
    && python3 -c "import torch, mujoco, rerun, can, serial; assert torch.__version__.startswith('2.13.0'), torch.__version__; assert mujoco.__version__ == '4.0.1', mujoco.__version__"

COPY ros2_ws/src /ws/src
RUN source /opt/ros/jazzy/setup.bash \
    && colcon build --event-handlers console_direct+ \
    && rm -rf build log

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "run", "sim_bridge", "sim_node"]
