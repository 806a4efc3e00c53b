"""Serial frame -> /reskin/tactile latency: the ReSkin board emulator (a pty, in this process)
writes 78 Hz binary frames whose chip-0 temperature encodes a frame counter; reskin_node and
binarizer_node run as their installed executables; this process matches each /reskin/tactile
message to its frame (tactile stamp = raw stamp, raw temperature = counter) and reports
write -> tactile and write -> raw latency p50/p99/max, plus the binarizer's per-message time.
Target: frame -> tactile p99 <= 5 ms.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/drivers_reskin_latency.py [--seconds 20]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import tempfile
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=78.0)
    ap.add_argument("--rt", action="store_true", help="SCHED_FIFO 50 for both nodes and the emulator (root)")
    a = ap.parse_args()

    import rclpy
    from ament_index_python.packages import get_package_prefix
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2

    from tactile_iht.hw.reskin_emulator import ReskinEmulator
    from iht_ros.rosutil import SENSOR_QOS, cloud_fields

    rng = np.random.default_rng(0)
    base = np.column_stack([rng.normal(0, 50e-6, 16), rng.normal(0, 50e-6, 16), rng.normal(-400e-6, 50e-6, 16)])
    counter = {"k": 0}

    def source(t):
        counter["k"] += 1
        temp = np.full(16, 30.0)
        temp[0] = 20.0 + (counter["k"] % 1000) * 0.01      # frame id, survives float32 and the wire
        return base + 0.2e-6 * rng.standard_normal(base.shape), temp

    link = os.path.join(tempfile.mkdtemp(prefix="reskin_lat_"), "reskin0")
    emu = ReskinEmulator(16, "binary", a.rate, source=source, link=link)
    emu.log_writes = True
    env = dict(os.environ)

    def exe(name):
        return os.path.join(get_package_prefix("reskin_driver"), "lib", "reskin_driver", name)
    # --rt: whole processes under SCHED_FIFO (chrt), so the DDS threads created by rclpy.init run
    # under it too; the nodes' realtime_priority parameter only reaches threads created after it.
    rt = []
    chrt = ["chrt", "-f", "50"] if a.rt else []
    if a.rt:      # the emulator thread stands in for the board's firmware
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    emu.start()
    procs = [subprocess.Popen(chrt + [exe("reskin_node"), "--ros-args", "-p", f"port:={link}", *rt], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT),
             subprocess.Popen(chrt + [exe("binarizer_node"), "--ros-args", *rt], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.STDOUT)]
    rclpy.init()
    node = rclpy.create_node("drivers_reskin_latency_bench")
    raw_by_stamp, tac, diags = {}, [], []

    def on_raw(m):
        k = int(round((cloud_fields(m, ("temperature",))[0, 0] - 20.0) / 0.01))
        raw_by_stamp[(m.header.stamp.sec, m.header.stamp.nanosec)] = (k, time.time())

    node.create_subscription(PointCloud2, "/reskin/raw", on_raw, SENSOR_QOS)
    node.create_subscription(PointCloud2, "/reskin/tactile",
                             lambda m: tac.append(((m.header.stamp.sec, m.header.stamp.nanosec), time.time())), SENSOR_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 10)
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < a.seconds + 5.0:     # + node start-up and buffer fill
            rclpy.spin_once(node, timeout_sec=0.01)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for p in procs:
            p.send_signal(signal.SIGINT)
            p.wait(timeout=10)
        emu.stop()
    # frame id k (mod 1000) -> the latest write time with that id before the message arrived
    writes = {}
    for idx, t in emu.write_log:
        writes.setdefault(idx % 1000, []).append(t)

    def latency(k, t_recv):
        ts = [t for t in writes.get(k % 1000, []) if t_recv - 1.0 <= t <= t_recv]   # ids repeat every 12.8 s
        return t_recv - max(ts) if ts else None

    lat_tac = [latency(raw_by_stamp[s][0], t) for s, t in tac if s in raw_by_stamp]
    lat_raw = [latency(k, t) for k, t in raw_by_stamp.values()]
    lat_tac = 1e3 * np.array([x for x in lat_tac if x is not None])
    lat_raw = 1e3 * np.array([x for x in lat_raw if x is not None])
    bvals = [{kv.key: kv.value for kv in st.values} for d in diags for st in d.status if "binarizer" in st.name]

    def stats(x):
        return {"n": int(x.size), "p50_ms": float(np.percentile(x, 50)), "p99_ms": float(np.percentile(x, 99)),
                "max_ms": float(x.max())} if x.size else {"n": 0}
    r = {"frames_written": emu.frames_written, "frame_to_raw": stats(lat_raw), "frame_to_tactile": stats(lat_tac),
         "binarizer": {k: bvals[-1].get(k) for k in ("process_p50_us", "process_p99_us", "process_max_us",
                                                      "input_rate_hz", "published")} if bvals else {}}
    print(json.dumps(r, indent=1))
    ft = r["frame_to_tactile"]
    if ft.get("n"):
        print(f"frame -> /reskin/tactile: p50 {ft['p50_ms']:.2f} / p99 {ft['p99_ms']:.2f} / max {ft['max_ms']:.2f} ms "
              f"over {ft['n']} frames (p99 <= 5 ms: {'ok' if ft['p99_ms'] <= 5 else 'MISSED'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
