# wire_world_node parameters (WireWorldNodeConfig in sim_bridge/wire_world_node.py; WorldConfig in
# tactile_iht/sim/world.py). tactile_mode, actuation and field_baseline are forced (raw, torque, true).
wire_world_node:
  ros__parameters:
    object: cylinder            # cylinder | cylinder_train | hammer | screwdriver | bottle
    scale: 1.0
    tilt_deg: 0.0
    seed: 0
    initial_grasp: scripted
    field_noise: true
    n_points: 1000
    friction: 1.0
    overlay: ""
    can_interface: udp_multicast  # across processes only inside a private network namespace (unshare -n)
    can_channel: 239.74.163.2
    can_udp_port: 43113
    reskin_link: /tmp/reskin_wire # reskin_node's port
    reskin_format: binary
    mocap_pos_std_m: 1.0e-4
    mocap_rot_std_rad: 2.0e-3
    faults: [""]                  # e.g. ["reskin:unplug@8:1", "can:stall@12:0.2", "can:foreign@16:0"]
    publish_model_signs: true
    realtime_priority: 40         # SCHED_FIFO (firmware stand-in): below allegro_node's 50; 0 = normal
    gil_switch_interval_s: 0.0005
