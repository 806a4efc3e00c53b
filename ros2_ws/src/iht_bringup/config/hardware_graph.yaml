# Overrides for the robot graph (loaded after each node's own parameter file). Wall time
# everywhere; device paths are set in the drivers' own files (reskin_node.yaml, allegro_node.yaml).
policy_node:
  ros__parameters:
    use_sim_time: false
allegro_node:
  ros__parameters:
    realtime_priority: 50     # SCHED_FIFO for the 300 Hz PD (docs/drivers.md "Real-time"); the node's own
                              # default is 0 so that it runs anywhere; without the privilege it warns and runs
