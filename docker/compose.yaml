# docker compose -f docker/compose.yaml <service>     (build context: the repository root)
#   sim            the simulated graph for one episode via the supervisor, bag + metrics in
#                  ./runs/sim_graph/<UTC time>/ (a new folder per run)
#   sim-launch     the same graph through ros2 launch (no supervisor, runs until Ctrl-C), bag in
#                  ./runs/sim_launch/bag_<UTC time>/ (a new bag per launch; hardware likewise)
#   hardware       the robot graph: ReSkin over serial, Allegro over SocketCAN (see docker/README.md)
x-common: &common
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: tactile-iht:jazzy
  network_mode: host            # DDS and SocketCAN live in the host's network namespace
  ipc: host                     # FastDDS shared-memory transport between the nodes
  environment:
    ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    ROS_AUTOMATIC_DISCOVERY_RANGE: ${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
  volumes:
    - ../runs:/ws/runs

services:
  sim:
    <<: *common
    # no --out: each run writes to its own runs/sim_graph/<UTC time>/ (the working directory is /ws)
    command: ["python3", "-m", "iht_bringup.sim_graph", "--record"]

  sim-launch:
    <<: *common
    command: ["ros2", "launch", "iht_bringup", "sim_graph.launch.py", "record:=true", "output:=/ws/runs/sim_launch"]

  hardware:
    <<: *common
    devices:
      - /dev/reskin:/dev/reskin   # the ReSkin board, named by docker/99-reskin.rules on the host
    # can0 must be up on the host first: ip link set can0 type can bitrate 1000000 && ip link set can0 up
    command: ["ros2", "launch", "iht_bringup", "hardware_graph.launch.py",
              "reskin_port:=/dev/reskin", "can_channel:=can0", "record:=true", "output:=/ws/runs/hardware"]
