# policy_node parameters (PolicyNodeConfig in translation_policy/policy_node.py).
policy_node:
  ros__parameters:
    use_sim_time: false         # the sim graph sets true (sim_node publishes /clock)
    checkpoint: ""              # "" = packaged tactile_iht/data/policies/s3_axis.pt
    modality: ""                # "" = the checkpoint's
    history: 0                  # 0 = the checkpoint's
    rate_hz: 20.0
    ramp_s: 2.0
    settle_s: 0.5
    stale_s: 0.1
    tactile_topic: /reskin/tactile
    stats_path: ""
    lockstep: false             # true: tick on the boundary joint state (sim_node lockstep; sim_graph --fast sets it)
