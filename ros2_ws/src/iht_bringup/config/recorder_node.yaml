# recorder_node parameters (see iht_bringup/recorder_node.py RecorderConfig for every field).
recorder_node:
  ros__parameters:
    output: ""                # "" = ./rosbag2_<date-time> in the working directory
    topics: ["/reskin/raw", "/reskin/tactile", "/allegro/joint_states", "/allegro/joint_cmd",
             "/object/pose", "/diagnostics", "/clock", "/policy/extrinsics", "/policy/action", "/sim/joint_target"]
    labels: ""                # e.g. "policy=s3_axis,object=cylinder,tilt_deg=0" -> metadata custom_data
    queue_depth: 1000
    chunk_size: 1048576
    flush_interval_s: 1.0
    compression: zstd
    discovery_period_s: 0.5
    drain_period_s: 0.005
