# replay_node parameters (ReplayConfig in iht_bringup/replay_node.py): sim_graph --replay BAG sets `bag`.
replay_node:
  ros__parameters:
    bag: ""                     # rosbag2 directory / .mcap whose /sim/joint_target (else /allegro/joint_cmd) is replayed
    lead_s: 0.1                 # send each command once /clock is this close to its stamp
