"""allegro_node's PD loop against the Allegro emulator (separate processes, python-can
udp_multicast in a private network namespace), with the other core loaded by a busy process and the emulator (unless --no-rt, the node runs under
SCHED_FIFO 50 pinned to CPU 0 and the emulator under SCHED_FIFO 40 on the other core):
achieved loop rate, period error p50/p99/max, overruns, and the position-feedback gaps the driver
saw. Targets: 300 Hz within 1 %, p99 period error <= 1 ms.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/drivers_pd_loop.py [--seconds 20] [--no-load]

Re-executes itself under `unshare -n` (root) with loopback multicast set up; no traffic leaves it.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
NETNS_FLAG = "TACTILE_IHT_IN_NETNS"


def busy(cpu: int) -> None:
    signal.signal(signal.SIGINT, lambda *_: os._exit(0))
    os.sched_setaffinity(0, {cpu})
    while True:
        pass


def run(seconds: float, load: bool, port: int, rt: bool) -> dict:
    import numpy as np
    import rclpy
    from ament_index_python.packages import get_package_prefix
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from tactile_iht import constants as C
    from iht_ros.rosutil import COMMAND_QOS, SENSOR_QOS

    env = dict(os.environ)
    procs = []
    if load and os.cpu_count() and os.cpu_count() > 1:
        procs.append(subprocess.Popen([sys.executable, "-c", f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
                                       f"import drivers_pd_loop as b; b.busy({os.cpu_count() - 1})"], env=env))
    ncpu = os.cpu_count() or 1
    other = {ncpu - 1} if ncpu > 1 else {0}
    # The emulator stands in for the hand's firmware (deterministic): SCHED_FIFO on the loaded core,
    # so feedback gaps measure the transport and the driver, not the emulator losing its CPU share.
    rt_emu = ["chrt", "-f", "40"] if rt else []
    emu_log = f"/tmp/drivers_pd_loop_emu_{os.getpid()}.json"
    procs.append(subprocess.Popen(rt_emu + ["taskset", "-c", str(min(other)), sys.executable, "-m", "tactile_iht.hw.allegro_emulator", "--interface", "udp_multicast",
                                   "--port", str(port), "--log", emu_log], env=env, stdout=subprocess.DEVNULL))
    exe = os.path.join(get_package_prefix("allegro_driver"), "lib", "allegro_driver", "allegro_node")
    # rt: the whole node under SCHED_FIFO 50 on CPU 0 (parameters realtime_priority, cpu). Raising only the PD thread is not enough in
    # Python: a normal-priority thread holding the GIL and preempted by other load stalls the PD
    # thread however high its priority (priority inversion through the GIL).
    node_p = subprocess.Popen([exe, "--ros-args", "-p", "can_interface:=udp_multicast", "-p", "can_channel:=239.74.163.2",
                               "-p", f"can_udp_port:={port}", "-p", "retry_s:=0.5"]
                              + (["-p", "realtime_priority:=50", "-p", "cpu:=0"] if rt else []), env=env,
                              stdout=open(os.path.join("/tmp", f"drivers_pd_loop_node_{os.getpid()}.log"), "w"),
                              stderr=subprocess.STDOUT, text=True)
    procs.append(node_p)
    rclpy.init()
    node = rclpy.create_node("drivers_pd_loop_bench")
    diags, states = [], []
    node.create_subscription(DiagnosticArray, C.TOPIC_DIAGNOSTICS, diags.append, 10)
    node.create_subscription(JointState, C.TOPIC_JOINT_STATES, lambda m: states.append(time.monotonic()), SENSOR_QOS)
    pub = node.create_publisher(JointState, C.TOPIC_JOINT_CMD, COMMAND_QOS)
    try:
        t0 = time.monotonic()
        while not states and time.monotonic() - t0 < 15:
            rclpy.spin_once(node, timeout_sec=0.05)
        t_start = time.monotonic()
        nxt = t_start
        k = 0
        while time.monotonic() - t_start < seconds:
            rclpy.spin_once(node, timeout_sec=0.005)
            if time.monotonic() >= nxt:      # a slow 20 Hz sine on every joint, like a policy
                nxt += 0.05
                k += 1
                q = C.HOME_POSE + 0.1 * np.sin(2 * np.pi * 0.5 * k * 0.05)
                pub.publish(JointState(name=list(C.JOINT_NAMES), position=q.tolist()))
        vals = [{kv.key: kv.value for kv in st.values} for d in diags for st in d.status if "allegro_node" in st.name]
        last = vals[-1] if vals else {}
    finally:
        node.destroy_node()
        rclpy.shutdown()
        for p in reversed(procs):
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    keys = ("state", "fault", "fault_after_configure_s", "rate_hz", "period_err_p50_ms", "period_err_p99_ms", "period_err_max_ms", "overruns",
            "ticks", "feedback_gap_p99_ms", "feedback_gap_max_ms")
    emu_gaps = {}
    if os.path.exists(emu_log):
        with open(emu_log) as f:
            emu_gaps = json.load(f).get("position_send_gap_ms", {})
        os.unlink(emu_log)
    return {"seconds": seconds, "load": load, "realtime": rt, **{k: last.get(k) for k in keys},
            "emulator_send_gap_ms": emu_gaps}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--no-load", action="store_true")
    ap.add_argument("--port", type=int, default=43130)
    ap.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO/pinning for the PD threads")
    a = ap.parse_args()
    if os.environ.get(NETNS_FLAG) != "1":
        setup = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; "
        cmd = setup + " ".join([f"{NETNS_FLAG}=1", sys.executable] + [f"'{x}'" for x in sys.argv])
        return subprocess.run(["unshare", "-n", "bash", "-c", cmd]).returncode
    r = run(a.seconds, not a.no_load, a.port, not a.no_rt)
    print(json.dumps(r, indent=1))
    rate = float(r["rate_hz"] or 0)
    p99 = float(r["period_err_p99_ms"] or 99)
    print(f"PD loop: {rate:.2f} Hz (target 300 +-1 %: {'ok' if abs(rate - 300) <= 3 else 'MISSED'}), "
          f"period error p50 {r['period_err_p50_ms']} / p99 {r['period_err_p99_ms']} / max {r['period_err_max_ms']} ms "
          f"(p99 <= 1 ms: {'ok' if p99 <= 1.0 else 'MISSED'}); feedback gap p99 {r['feedback_gap_p99_ms']} "
          f"max {r['feedback_gap_max_ms']} ms (emulator's own send gaps {r['emulator_send_gap_ms']}); "
          f"state {r['state']} {r['fault']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
