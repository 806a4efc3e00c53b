# binarizer_node: the paper's two-buffer rule (tactile_iht/tactile/binarizer.py).
binarizer_node:
  ros__parameters:
    binarizer.history: 50
    binarizer.current: 10
    binarizer.window: 10
    binarizer.alpha: 0.4
    binarizer.thresholds: [0.75e-6, 0.70e-6, 0.67e-6]   # tesla, pad axes x, y, z
    binarizer.axis_perm: [0, 1, 2]                      # pad axis k <- magnetometer axis perm[k]
    binarizer.axis_sign: [1, 1, 1]
