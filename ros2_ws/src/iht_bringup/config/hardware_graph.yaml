# Overrides for the robot graph (loaded after each node's own parameter file). Wall time
# everywhere; device paths are set in the drivers' own files (reskin_node.yaml, allegro_node.yaml).
# The control path (reskin_node, binarizer_node, policy_node) keeps normal scheduling here; each
# has `realtime_priority` and `nice` for a robot PC where other load starves it (measurements and
# the trade-off: docs/sim_graph.md "Stale inputs").
policy_node:
  ros__parameters:
    use_sim_time: false
allegro_node:
  ros__parameters:
    realtime_priority: 50     # SCHED_FIFO for the 300 Hz PD (docs/drivers.md "Real-time"); the node's own
                              # default is 0 so that it runs anywhere; without the privilege it warns and runs
