# allegro_node: Allegro Hand V4 over CAN with the 300 Hz PD (tactile_iht/hw/allegro_hand.py).
allegro_node:
  ros__parameters:
    can_interface: socketcan      # ip link set can0 type can bitrate 1000000; ip link set can0 up
    can_channel: can0
    pd_hz: 300.0
    gains.kp: [3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0, 3.0]   # N*m/rad
    gains.kd: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]   # N*m*s/rad
    gains.tau_max: [0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7]
    unit_torque_limit: 0.5        # first clamp (normalised), then the per-joint PWM table
    position_period_ms: 3
    command_timeout_s: 0.15
    command_timeout_action: hold  # or limp
    feedback_warn_s: 0.01         # a later full position set: DEGRADED (WARN, counted, torque held)
    feedback_timeout_s: 0.1       # none for this long: dead bus -> zero torque, System OFF (fault)
    max_target_rate: 3.0          # rad/s
    temperature_limit_c: 70.0
    auto_configure: true
    auto_activate: true
    driver_process: true          # CAN, PD and watchdogs in a process of their own (no GIL shared with the executor)
