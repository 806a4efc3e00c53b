"""Runs inside a private network namespace (see test_allegro_node.py): the Allegro emulator and
allegro_node (shipped defaults) as separate processes over python-can udp_multicast, driven
through ROS topics from here. The emulator reports hand-info status 0x04 (a warning bit) and the
captured 246 deg C temperature glitch from the start, and stops reporting positions for 40 ms
every 2 s (late feedback, not a dead bus). Prints one JSON line with what it measured."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from tactile_iht import constants as C
from iht_ros.rosutil import COMMAND_QOS, SENSOR_QOS, joint_vector


def main(work: str, port: int, node_exe: str) -> None:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    emu_log = os.path.join(work, "emu.json")
    emu = _popen([sys.executable, "-m", "tactile_iht.hw.allegro_emulator", "--interface", "udp_multicast",
                            "--port", str(port), "--log", emu_log, "--fault", "status@0:4", "--fault", "overtemp@0:246"]
                           + [x for t in range(3, 17, 2) for x in ("--fault", f"stall@{t}:0.04")], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    node_p = _popen([node_exe, "--ros-args", "-p", "can_interface:=udp_multicast",
                               "-p", "can_channel:=239.74.163.2", "-p", f"can_udp_port:={port}",
                               "-p", "retry_s:=0.5"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rclpy.init()
    node = rclpy.create_node("allegro_graph_check")
    states, diags = [], []
    node.create_subscription(JointState, C.TOPIC_JOINT_STATES, lambda m: states.append((time.monotonic(), m)), SENSOR_QOS)
    node.create_subscription(DiagnosticArray, C.TOPIC_DIAGNOSTICS, diags.append, 10)
    pub = node.create_publisher(JointState, C.TOPIC_JOINT_CMD, COMMAND_QOS)
    out = {}

    def spin(seconds, cmd=None):
        t_end = time.monotonic() + seconds
        nxt = time.monotonic()
        while time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.005)
            if cmd is not None and time.monotonic() >= nxt:
                nxt += 0.05
                pub.publish(cmd())

    t0 = time.monotonic()
    while not states and time.monotonic() - t0 < 10:
        spin(0.1)
    if not states:
        node_p.send_signal(signal.SIGINT)
        print("RESULT " + json.dumps({"error": "no joint states", "node_out": node_p.communicate(timeout=10)[0][-3000:]}))
        emu.kill()
        return
    out["first_state_s"] = time.monotonic() - t0
    target = C.HOME_POSE.copy(); target[1] += 0.3; target[13] += 0.2
    order = np.random.default_rng(0).permutation(16)       # by name, any order

    def good():
        m = JointState(name=[C.JOINT_NAMES[i] for i in order], position=target[order].tolist())
        m.header.stamp = node.get_clock().now().to_msg()
        return m
    n0 = len(states)
    spin(2.0, good)
    ts = [t for t, _ in states[n0:]]
    out["state_rate_hz"] = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 else 0.0
    q = joint_vector(states[-1][1], "position")
    out["tracking_err_max"] = float(np.abs(q - target).max())
    out["effort_max"] = float(np.abs(joint_vector(states[-1][1], "effort")).max())
    for bad in (JointState(name=list(C.JOINT_NAMES), position=[float("nan")] * 16),
                JointState(name=["joint_0.0", "bogus"], position=[0.0, 0.0]),
                JointState(name=list(C.JOINT_NAMES), position=[0.0] * 3)):
        pub.publish(bad)
        spin(0.05)
    spin(0.3, good)
    out["err_after_bad"] = float(np.abs(joint_vector(states[-1][1], "position") - target).max())
    spin(1.3)                    # no commands: stale after 0.15 s, diagnostics at 1 Hz
    vals = [{kv.key: kv.value for kv in st.values} | {"_level": int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level), "_msg": st.message}
            for d in diags for st in d.status if "allegro_node" in st.name]
    out["diag_last"] = vals[-1] if vals else {}
    out["stale_seen"] = any("stale" in v["_msg"] for v in vals)
    out["late_seen"] = any("feedback late" in v["_msg"] for v in vals)
    out["diag_levels"] = [v["_level"] for v in vals]
    out["err_when_stale"] = float(np.abs(joint_vector(states[-1][1], "position") - target).max())
    t_term = time.monotonic()
    node_p.send_signal(signal.SIGTERM)
    try:
        out["node_out"] = node_p.communicate(timeout=10)[0][-3000:]
    except subprocess.TimeoutExpired:
        node_p.kill()
        out["node_out"] = "killed"
    out["node_rc"] = node_p.returncode
    out["node_exit_s"] = time.monotonic() - t_term
    emu.send_signal(signal.SIGINT)
    try:
        emu.communicate(timeout=30)   # (10 s was once too short on this shared machine)
    except subprocess.TimeoutExpired:
        emu.send_signal(signal.SIGUSR1)   # the emulator prints its threads' stacks
        time.sleep(0.5)
        emu.kill()
        print("RESULT " + json.dumps({"error": "the emulator ignored SIGINT for 30 s",
                                      "emu_out": emu.communicate()[0][-4000:]}), flush=True)
        return
    with open(emu_log) as f:
        log = json.load(f)
    out["emu_tail"] = [[e[1], e[2] if e[1] != "torque" else (e[2] == [0] * 16)] for e in log["events"][-8:]]
    out["emu_torque_frames"] = log["torque_frames"]
    node.destroy_node()
    rclpy.shutdown()
    print("RESULT " + json.dumps(out), flush=True)


_CHILDREN: list = []


def _popen(*args, **kw):
    p = subprocess.Popen(*args, **kw)
    _CHILDREN.append(p)
    return p


if __name__ == "__main__":
    try:
        main(sys.argv[1], int(sys.argv[2]), sys.argv[3])
    finally:          # never leave the emulator or the node behind, whatever failed above
        for child in _CHILDREN:
            if child.poll() is None:
                child.kill()
                child.wait(timeout=5)
