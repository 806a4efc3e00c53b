# Overrides for the robot graph (loaded after each node's own parameter file). Wall time
# everywhere; device paths are set in the drivers' own files (reskin_node.yaml, allegro_node.yaml).
policy_node:
  ros__parameters:
    use_sim_time: false
