# reskin_node: ReSkin palm board over serial (see tactile_iht/hw/reskin_device.py for every field).
reskin_node:
  ros__parameters:
    port: /dev/ttyACM0            # or /dev/serial/by-id/usb-Adafruit_... (udev name, reopened by path)
    format: binary                # binary burst frames (16*N+2 bytes) or text
    num_chips: 16                 # 16 on the palm, 5 on the stock 5X board
    stale_timeout_s: 0.1          # no valid frame this long -> stale, reopen with back-off
    reconnect_min_s: 0.05
    reconnect_max_s: 2.0
    baseline_samples: 20          # K samples averaged at start / ~/rezero, compared with it after a reconnect
    rest_tolerance_ut: 0.5        # after a reconnect: re-zero only if the first K agree with the baseline within this
    rest_std_ut: 1.0              # ... and their std is within this (else the previous baseline is kept)
    temp_max_c: 85.0              # over-temperature: reported (diagnostics ERROR), frames not delivered
    drop_duplicates: true
