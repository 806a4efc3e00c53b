# Overrides for the simulated graph (loaded after each node's own parameter file).
# sim_node publishes /clock; every other node follows it.
policy_node:
  ros__parameters:
    use_sim_time: true
binarizer_node:
  ros__parameters:
    use_sim_time: true
recorder_node:
  ros__parameters:
    use_sim_time: true
viewer_node:
  ros__parameters:
    use_sim_time: true
