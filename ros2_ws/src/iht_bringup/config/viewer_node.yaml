# viewer_node parameters (see iht_bringup/viewer_node.py ViewerConfig for every field).
viewer_node:
  ros__parameters:
    rrd_path: iht_viewer.rrd     # "" = no file
    connect_url: ""              # e.g. rerun+http://127.0.0.1:9876/proxy
    serve: false                 # true: local rerun server on 127.0.0.1 + web viewer
    grpc_port: 9876
    web_port: 9090
    memory_limit: 1GB
    tactile_topic: /reskin/tactile
    hand_hz: 30.0
    scene_object: cylinder_train
    nice: 10                     # an observer: yields the CPU to the control path on a loaded machine
