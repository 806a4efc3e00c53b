"""Run inside a private network namespace (test_allegro_node.py starts it): the Allegro emulator
and allegro_node (its shipped defaults: the driver core in a process of its own) over
udp_multicast; the hand tracking a target, then one process killed with SIGKILL:

- ``core``: the driver core process. The node must send zero torque -> System OFF -> period 0 on
  a bus handle of its own, say so in /diagnostics (ERROR), publish no more joint states, and still
  stop cleanly (exit 0) on SIGTERM.
- ``node``: allegro_node itself. The core must see its call pipe close, send the same sequence and
  exit.

Prints one ``RESULT <json>`` line."""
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

from iht_ros.rosutil import COMMAND_QOS, SENSOR_QOS
from tactile_iht import constants as C


def alive(pid: int) -> bool:
    """pid exists and is not a zombie (a reparented child that exited waits for its reaper)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(ln.startswith("State:") and "Z" in ln.split()[1] for ln in f)
    except OSError:
        return False


def main(work: str, port: int, node_exe: str, victim: str) -> dict:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    emu_log = os.path.join(work, f"emu_{victim}.json")
    children.append(subprocess.Popen([sys.executable, "-m", "tactile_iht.hw.allegro_emulator", "--interface",
                                      "udp_multicast", "--port", str(port), "--log", emu_log], env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
    emu = children[-1]
    node_log = open(os.path.join(work, f"node_{victim}.log"), "w")
    children.append(subprocess.Popen([node_exe, "--ros-args", "-p", "can_interface:=udp_multicast",
                                      "-p", "can_channel:=239.74.163.2", "-p", f"can_udp_port:={port}",
                                      "-p", "retry_s:=0.5"], env=env, stdout=node_log, stderr=subprocess.STDOUT))
    node_p = children[-1]
    rclpy.init()
    node = rclpy.create_node("core_fault_check")
    states, diags = [], []
    node.create_subscription(JointState, C.TOPIC_JOINT_STATES, lambda m: states.append(time.monotonic()), SENSOR_QOS)
    node.create_subscription(DiagnosticArray, C.TOPIC_DIAGNOSTICS,
                             lambda m: diags.extend((time.monotonic(), st) for st in m.status if "allegro_node" in st.name), 10)
    pub = node.create_publisher(JointState, C.TOPIC_JOINT_CMD, COMMAND_QOS)
    target = C.HOME_POSE.copy()
    target[1] += 0.3

    def spin(seconds, until=None):
        t_end, nxt = time.monotonic() + seconds, time.monotonic()
        while time.monotonic() < t_end and not (until and until()):
            rclpy.spin_once(node, timeout_sec=0.005)
            if time.monotonic() >= nxt:
                nxt += 0.05
                pub.publish(JointState(name=list(C.JOINT_NAMES), position=target.tolist()))

    def values(st):
        return {kv.key: kv.value for kv in st.values}

    spin(20.0, lambda: len(states) > 300 and any(values(st).get("state") == "active" for _, st in diags))
    active = [values(st) for _, st in diags if values(st).get("state") == "active"]
    if not active:
        return {"error": "the hand never became active", "states": len(states)}
    out = {"core_pid": int(active[-1]["core_pid"]), "node_pid": node_p.pid}
    core_pids.append(out["core_pid"])
    t_kill = time.monotonic()
    if victim == "core":
        os.kill(out["core_pid"], signal.SIGKILL)
        spin(2.5)
        after = [st for t, st in diags if t > t_kill + 0.05]
        out["diag_after"] = [[int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level),
                              st.message] for st in after]
        out["states_after_kill"] = sum(1 for t in states if t > t_kill + 0.2)
        node_p.send_signal(signal.SIGTERM)
        try:
            node_p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            node_p.kill()
        out["node_rc"] = node_p.returncode
    else:
        node_p.kill()
        node_p.wait(timeout=10)
        t_end = time.monotonic() + 5.0
        while alive(out["core_pid"]) and time.monotonic() < t_end:
            time.sleep(0.01)
        out["core_alive_after_s"] = time.monotonic() - t_kill
        out["core_alive"] = alive(out["core_pid"])
    time.sleep(0.3)
    emu.send_signal(signal.SIGINT)
    emu.wait(timeout=30)
    with open(emu_log) as f:
        log = json.load(f)
    out["after_kill"] = [[round(e[0] - t_kill, 4), e[1], (e[2] == [0] * 16) if e[1] == "torque" else e[2]]
                         for e in log["events"] if e[0] > t_kill]
    node_log.close()
    out["node_log_tail"] = open(node_log.name).read()[-2000:]
    node.destroy_node()
    rclpy.shutdown()
    return out


children: list = []
core_pids: list[int] = []

if __name__ == "__main__":
    try:
        result = main(sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4])
    except Exception as e:  # noqa: BLE001 - reported to the test, never a hang
        result = {"error": repr(e)}
    finally:          # never leave the emulator, the node or its core behind
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait(timeout=5)
        for pid in core_pids:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
    print("RESULT " + json.dumps(result, default=float), flush=True)
