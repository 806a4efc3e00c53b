"""`sim_graph --wire`: the robot's graph (graph.hardware_graph: reskin_node, binarizer_node,
allegro_node, policy_node, + recorder, viewer) against the simulated world at the wire level
(sim_bridge wire_world_node: the Allegro V4 on CAN, the ReSkin board on a pty, motion capture).

CAN across processes is python-can udp_multicast, so the supervisor re-executes itself inside a
private network namespace (`unshare -n`, lo up with multicast and a 224.0.0.0/4 route, as
benchmarks/drivers_pd_loop.py does): no frame leaves it, and DDS runs on lo inside it.
No rclpy here.
"""
from __future__ import annotations

import ipaddress
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

from .graph import NodeProc, hardware_graph

NETNS_FLAG = "IHT_SIM_GRAPH_IN_NETNS"
NETNS_SETUP = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
WIRE_NODES = ("wire_world_node", "reskin_node", "binarizer_node", "allegro_node", "policy_node",
              "recorder_node", "viewer_node")
WORLD = "wire_world_node"
MODEL_SIGNS = "/sim/reskin/model_tactile"   # sim_bridge.sim_node.TOPIC_MODEL_SIGNS (no rclpy import here)


def recorder_topics() -> list[str]:
    """The topics of the installed recorder_node.yaml."""
    import yaml
    from ament_index_python.packages import get_package_share_directory
    path = Path(get_package_share_directory("iht_bringup")) / "config" / "recorder_node.yaml"
    return list(yaml.safe_load(path.read_text())["recorder_node"]["ros__parameters"]["topics"])


def check_wire_options(a) -> None:
    """The wires, before anything starts: ValueError naming the option."""
    if a.can_interface == "udp_multicast":
        try:
            ok = ipaddress.ip_address(a.can_channel).is_multicast
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"--can-channel {a.can_channel!r}: not a multicast group address (udp_multicast)")
    elif not os.path.exists(f"/sys/class/net/{a.can_channel}"):
        raise ValueError(f"--can-channel {a.can_channel!r}: no such CAN interface ({a.can_interface}; "
                         "inside the graph's private network namespace only lo exists)")
    if a.reskin_link:
        d = Path(a.reskin_link).resolve().parent
        if not d.is_dir():
            raise ValueError(f"--reskin-link {a.reskin_link}: the folder {d} does not exist")
        if os.path.exists(a.reskin_link) and not os.path.islink(a.reskin_link):
            raise ValueError(f"--reskin-link {a.reskin_link}: exists and is not a symlink (not replaced)")
    if shutil.which("unshare") is None and os.environ.get(NETNS_FLAG) != "1":
        raise ValueError("--wire needs `unshare -n` (util-linux, root) for cross-process virtual CAN")


def make_wire_graph(a, out: Path, extra: dict[str, dict], labels: str) -> list[NodeProc]:
    """wire_world_node, then the hardware graph with the wires pointed at it (the only overrides
    of the robot's parameters: the CAN bus, the serial port)."""
    link = str(Path(a.reskin_link).resolve()) if a.reskin_link else str((out / "reskin0").resolve())
    can = {"can_interface": a.can_interface, "can_channel": a.can_channel,
           **({"can_udp_port": int(a.can_port)} if a.can_interface == "udp_multicast" else {})}
    world = {"object": a.object, "tilt_deg": float(a.tilt), "seed": int(a.seed), "reskin_link": link, **can,
             **({"faults": list(a.fault)} if a.fault else {}),
             **({"overlay": str(Path(a.overlay).resolve())} if a.overlay else {}), **extra.get(WORLD, {})}
    policy = {**({"checkpoint": str(Path(a.checkpoint).resolve())} if a.checkpoint else {}), **extra.get("policy_node", {})}
    # the recorder's own topics plus the skin model's signs, for the binarizer agreement
    recorder = {"output": str(out / "bag"), "labels": labels, "topics": recorder_topics() + [MODEL_SIGNS],
                **extra.get("recorder_node", {})}
    viewer = {"rrd_path": str(out / "viewer.rrd"), "scene_object": a.object, **extra.get("viewer_node", {})}
    procs = hardware_graph(record=a.record, viewer=a.viewer, policy=policy, recorder=recorder,
                           reskin={"port": link, **extra.get("reskin_node", {})},
                           allegro={**can, **extra.get("allegro_node", {})}, viewer_params=viewer)
    for p in procs:
        if p.name == "binarizer_node":
            p.overrides.update(extra.get("binarizer_node", {}))
    return [NodeProc(WORLD, "sim_bridge", WORLD, [("sim_bridge", f"{WORLD}.yaml")], world)] + procs


LEVELS = ("OK", "WARN", "ERROR", "STALE")


def device_events(bag_path: Path, t_start: float | None) -> list[dict]:
    """Every level change of every /diagnostics status in the bag (the drivers' faults, stale
    inputs, recoveries), in time order: {"status", "level", "t_s" (from the episode start, wall
    receipt of the recorder), "message"}. The first message of each status is listed only if it
    is not OK."""
    from tactile_iht import constants as C
    from tactile_iht.io import read_bag
    d = read_bag(bag_path, topics=[C.TOPIC_DIAGNOSTICS]).diagnostics()
    t0 = t_start if t_start is not None else (float(d.stamp[0]) if len(d) else 0.0)
    last: dict[str, int] = {}
    out = []
    for stamp, row in zip(d.stamp, d.statuses):
        for st in row:
            prev = last.get(st.name, 0)
            if st.level != prev:
                out.append({"status": st.name, "level": LEVELS[st.level] if 0 <= st.level < 4 else str(st.level),
                            "t_s": round(float(stamp) - t0, 3), "message": st.message})
            last[st.name] = st.level
    return out


def world_pauses(bag_path: Path, t_start: float | None) -> list[tuple[float, float]]:
    """(t_s from the episode start, ms) of every wire_world_node diagnostics message that reports
    the hand's position reports paused (the world not keeping real time; hw.wire_world)."""
    from tactile_iht import constants as C
    from tactile_iht.hw.wire_world import KEY_REPORT_PAUSE, WORLD_STATUS
    from tactile_iht.io import read_bag
    d = read_bag(bag_path, topics=[C.TOPIC_DIAGNOSTICS]).diagnostics()
    t0 = t_start if t_start is not None else (float(d.stamp[0]) if len(d) else 0.0)
    out = []
    for stamp, row in zip(d.stamp, d.statuses):
        for st in row:
            if st.name == WORLD_STATUS and float(st.values.get(KEY_REPORT_PAUSE, 0) or 0) > 0:
                out.append((round(float(stamp) - t0, 3), float(st.values[KEY_REPORT_PAUSE])))
    return out


FEEDBACK_SILENCE = re.compile(r"no full position set for ([\d.]+) ms")


def world_stall_behind(fault: dict, pauses: list[tuple[float, float]], window_s: float = 1.5) -> float | None:
    """The world's position-report pause (ms) that explains a driver's feedback fault, else None:
    reported within window_s of the fault's report (both come at 1 Hz) and at least half the
    silence the driver saw. Then the simulated hand went silent, not the driver or the wire."""
    m = FEEDBACK_SILENCE.search(fault["message"])
    if m is None:
        return None
    near = [ms for t, ms in pauses if abs(t - fault["t_s"]) <= window_s]
    return max(near) if near and max(near) >= 0.5 * float(m.group(1)) else None


def in_netns() -> bool:
    return os.environ.get(NETNS_FLAG) == "1"


def reexec_in_netns(argv: list[str]) -> int:
    """Run `python -m iht_bringup.sim_graph argv` inside a new network namespace; forward SIGINT
    and SIGTERM to it and return its exit code."""
    cmd = f"{NETNS_SETUP} && exec " + " ".join(_quote(x) for x in [sys.executable, "-m", "iht_bringup.sim_graph", *argv])
    env = dict(os.environ, **{NETNS_FLAG: "1"})
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    child = subprocess.Popen(["unshare", "-n", "bash", "-c", cmd], env=env)
    old = {s: signal.signal(s, lambda sig, _f: child.send_signal(sig)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while True:
            try:
                return child.wait()
            except KeyboardInterrupt:
                child.send_signal(signal.SIGINT)
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def _quote(x: str) -> str:
    import shlex
    return shlex.quote(x)
