# reskin_node: ReSkin palm board over serial (see tactile_iht/hw/reskin_device.py for every field).
reskin_node:
  ros__parameters:
    port: /dev/ttyACM0            # or /dev/serial/by-id/usb-Adafruit_... (udev name, reopened by path)
    format: binary                # binary burst frames (16*N+2 bytes) or text
    num_chips: 16                 # 16 on the palm, 5 on the stock 5X board
    stale_timeout_s: 0.1          # no valid frame this long -> stale, reopen with back-off
    reconnect_min_s: 0.05
    reconnect_max_s: 2.0
    baseline_samples: 20          # K samples averaged at start / reconnect / ~/rezero
    drop_duplicates: true
