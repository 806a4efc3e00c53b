# sim_node parameters (SimNodeConfig in sim_bridge/sim_node.py; WorldConfig in tactile_iht/sim/world.py).
sim_node:
  ros__parameters:
    object: cylinder            # cylinder | cylinder_train | hammer | screwdriver | bottle
    scale: 1.0
    tilt_deg: 0.0               # + puts the translation direction (world +y) uphill
    tactile_mode: tactile       # tactile -> /reskin/tactile ; raw -> /reskin/raw (run binarizer_node)
    seed: 0
    initial_grasp: scripted     # scripted | none
    tactile_noise: true
    field_noise: true
    n_points: 1000
    friction: 1.0
    overlay: ""                 # mismatch overlay YAML (python -m tactile_iht.mismatch -> overlay.yaml); "" = none
    real_time_factor: 1.0       # 0 = as fast as possible
    start_paused_s: 0.0
    start_on_request: false     # true: hold time at 0 until ~/start (the supervisor, once every listener hears every publisher)
    publish_model_signs: true   # raw mode: skin-model signs on /sim/reskin/model_tactile
    lockstep: false             # true: wait for the policy at each 1/20 s boundary (use with real_time_factor 0)
    lockstep_timeout_s: 1.0
    encoder_ticks: true         # joint positions in whole encoder ticks, as the hand reports them; false = exact
    mocap_noise: true           # /object/pose with motion-capture noise (0.1 mm, 2 mrad); false = exact
