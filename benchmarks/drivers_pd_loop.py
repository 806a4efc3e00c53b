"""allegro_node's PD loop against the Allegro emulator (separate processes, python-can
udp_multicast in a private network namespace), with the other core loaded by a busy process and the emulator (unless --no-rt, the node runs under
SCHED_FIFO 50 pinned to CPU 0; the emulator, standing in for the hand's firmware, runs under
SCHED_FIFO 40 on the other core unless --emu-no-rt):
achieved loop rate, period error p50/p99/max, overruns, the position-feedback gaps the driver
saw (p99/max over the last ~9 s, the longest and the number of late sets over the whole run), the
diagnostics levels it published, and whether it faulted. Targets: 300 Hz within 1 %, p99 period
error <= 1 ms, no fault.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/drivers_pd_loop.py [--seconds 20] [--no-load]
        [--busy N] [--no-rt] [--param feedback_timeout_s:=0.01]

--core-only runs the driver core (AllegroHand, no rclpy) in its own process instead of the node: the
same PD thread, receive thread and diagnostics calls without the ROS executor, which shows what
the executor in the same process costs the loop. --busy N adds N unpinned busy processes (a loaded machine: with 2 cores, --busy 2 gives every
core two runnable processes besides the driver); --param passes node parameters;
--readers N adds N processes subscribed to /allegro/joint_states (a graph's policy, recorder, viewer).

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


def busy(cpu: int | None) -> None:
    signal.signal(signal.SIGINT, lambda *_: os._exit(0))
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    while True:
        pass


def start_load_and_emulator(load: bool, n_busy: int, port: int, emu_rt: bool, env: dict) -> tuple[list, str]:
    procs = []
    if load and os.cpu_count() and os.cpu_count() > 1:
        procs.append(subprocess.Popen([sys.executable, "-c", f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
                                       f"import drivers_pd_loop as b; b.busy({os.cpu_count() - 1})"], env=env))
    for _ in range(n_busy):
        procs.append(subprocess.Popen([sys.executable, "-c", f"import sys; sys.path.insert(0, {os.path.dirname(__file__)!r}); "
                                       f"import drivers_pd_loop as b; b.busy(None)"], env=env))
    ncpu = os.cpu_count() or 1
    other = {ncpu - 1} if ncpu > 1 else {0}
    # The emulator stands in for the hand's firmware (deterministic, not on the host): SCHED_FIFO on
    # the loaded core also with --no-rt (that flag is about the node), so feedback gaps measure the
    # transport and the driver, not the emulator losing its CPU share (--emu-no-rt: it does).
    rt_emu = ["chrt", "-f", "40"] if emu_rt else []
    emu_log = f"/tmp/drivers_pd_loop_emu_{os.getpid()}.json"
    procs.append(subprocess.Popen(rt_emu + ["taskset", "-c", str(min(other)), sys.executable, "-m", "tactile_iht.hw.allegro_emulator", "--interface", "udp_multicast",
                                   "--port", str(port), "--log", emu_log], env=env, stdout=subprocess.DEVNULL))
    return procs, emu_log


def stop_all(procs: list) -> None:
    for p in reversed(procs):
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


def emulator_gaps(emu_log: str) -> dict:
    if not os.path.exists(emu_log):
        return {}
    with open(emu_log) as f:
        gaps = json.load(f).get("position_send_gap_ms", {})
    os.unlink(emu_log)
    return gaps


def start_node(port: int, rt: bool, params: tuple[str, ...], log_name: str, cpu: int | None = 0,
               prefix: tuple[str, ...] = ()) -> subprocess.Popen:
    """allegro_node on the emulator's udp_multicast bus (its command line after `prefix`, e.g.
    chrt); its output goes to /tmp/<log_name>.
    rt: the whole node under SCHED_FIFO 50 (parameter realtime_priority), pinned to `cpu` unless
    None (parameter cpu). Raising only the PD thread is not enough in Python: a normal-priority
    thread holding the GIL and preempted by other load stalls the PD thread however high its
    priority (priority inversion through the GIL)."""
    from ament_index_python.packages import get_package_prefix
    exe = os.path.join(get_package_prefix("allegro_driver"), "lib", "allegro_driver", "allegro_node")
    rt_params = (["-p", "realtime_priority:=50"] + ([] if cpu is None else ["-p", f"cpu:={cpu}"])) if rt else []
    return subprocess.Popen([*prefix, exe, "--ros-args", "-p", "can_interface:=udp_multicast", "-p", "can_channel:=239.74.163.2",
                             "-p", f"can_udp_port:={port}", "-p", "retry_s:=0.5"] + rt_params
                            + [x for kv in params for x in ("-p", kv)], env=dict(os.environ),
                            stdout=open(os.path.join("/tmp", log_name), "w"), stderr=subprocess.STDOUT, text=True)


def node_diagnostics(diags: list) -> tuple[dict, dict]:
    """allegro_node's /diagnostics messages -> (its last key/value set, counts of its levels and
    up to three distinct warning messages)."""
    sts = [st for d in diags for st in d.status if "allegro_node" in st.name]
    vals = [{kv.key: kv.value for kv in st.values} for st in sts]
    levels = [int.from_bytes(st.level, "little") if isinstance(st.level, bytes) else int(st.level) for st in sts]
    return (vals[-1] if vals else {}), {"ok": levels.count(0), "warn": levels.count(1), "error": levels.count(2),
                                        "warn_messages": sorted({st.message for st, lv in zip(sts, levels) if lv == 1})[:3]}


def reexec_in_netns() -> int | None:
    """Outside the private network namespace: run this command line again under `unshare -n` with
    loopback multicast set up and return its exit code; inside it: None (go on)."""
    if os.environ.get(NETNS_FLAG) == "1":
        return None
    setup = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; "
    cmd = setup + " ".join([f"{NETNS_FLAG}=1", sys.executable] + [f"'{x}'" for x in sys.argv])
    return subprocess.run(["unshare", "-n", "bash", "-c", cmd]).returncode


def run_core(seconds: float, load: bool, port: int, rt: bool, n_busy: int, params: tuple[str, ...],
             emu_rt: bool) -> dict:
    env = dict(os.environ)
    procs, emu_log = start_load_and_emulator(load, n_busy, port, emu_rt, env)
    try:
        child = subprocess.run([sys.executable, os.path.abspath(__file__), "--core-child", "--seconds", str(seconds),
                                "--port", str(port)] + ([] if rt else ["--no-rt"])
                               + [x for kv in params for x in ("--param", kv)],
                               env=env, capture_output=True, text=True, timeout=seconds + 60)
    finally:
        stop_all(procs)
    lines = [ln for ln in child.stdout.splitlines() if ln.startswith("CORE ")]
    if not lines:
        raise RuntimeError(f"core child failed: {child.stdout[-2000:]}{child.stderr[-2000:]}")
    r = json.loads(lines[-1][5:])
    return {"seconds": seconds, "load": load, "busy": n_busy, "realtime": rt, "emulator_realtime": emu_rt,
            "params": list(params), "core_only": True, **r, "emulator_send_gap_ms": emulator_gaps(emu_log)}


def core_child(seconds: float, port: int, rt: bool, params: tuple[str, ...]) -> None:
    """--core-only: the driver core (AllegroHand) alone in this process, no rclpy: same CAN transport,
    same 20 Hz sine targets, stats() once a second like the node's diagnostics. Prints one JSON line."""
    import dataclasses
    import gc
    import threading

    import numpy as np

    from tactile_iht import constants as C
    from tactile_iht.hw.allegro_hand import AllegroConfig, AllegroHand, ConfigureError, apply_realtime
    from tactile_iht.hw.can_transport import PythonCanTransport
    types = {f.name: type(f.default) for f in dataclasses.fields(AllegroConfig)}
    kw = {k: types[k](v) for k, v in (p.split(":=", 1) for p in params)}
    cfg = AllegroConfig(can_interface="udp_multicast", can_channel="239.74.163.2", can_udp_port=port,
                        **({"realtime_priority": 50, "cpu": 0} if rt else {}), **kw)
    sys.setswitchinterval(cfg.gil_switch_interval_s)
    err = apply_realtime(cfg.realtime_priority, cfg.cpu)
    hand = AllegroHand(cfg, lambda: PythonCanTransport("udp_multicast", cfg.can_channel, port=port))
    gc.collect()
    gc.freeze()
    t0 = time.monotonic()
    while True:
        try:
            hand.configure()
            break
        except (ConfigureError, OSError):
            if time.monotonic() - t0 > 15:
                raise
            hand.cleanup()
            time.sleep(0.5)
    hand.activate()
    levels: list[str] = []
    stop = threading.Event()

    def diagnostics():
        while not stop.wait(cfg.diagnostics_period_s):
            hand.stats()
            levels.append(hand.health()[0])
    threading.Thread(target=diagnostics, daemon=True).start()
    t_start = nxt = time.monotonic()
    k = 0
    while time.monotonic() - t_start < seconds:
        nxt += 0.05
        k += 1
        hand.set_command(C.HOME_POSE + 0.1 * np.sin(2 * np.pi * 0.5 * k * 0.05))
        time.sleep(max(0.0, nxt - time.monotonic()))
    stop.set()
    st = hand.stats()
    hand.close()
    st["diagnostics"] = {lv: levels.count(lv) for lv in ("ok", "warn", "error")}
    st["realtime_error"] = err
    print("CORE " + json.dumps({k: (v.item() if hasattr(v, "item") else v) for k, v in st.items()}), flush=True)


READER = """
import rclpy, sys
from sensor_msgs.msg import JointState
from tactile_iht import constants as C
from iht_ros.rosutil import SENSOR_QOS
rclpy.init()
n = rclpy.create_node("pd_loop_reader_" + sys.argv[1])
n.create_subscription(JointState, C.TOPIC_JOINT_STATES, lambda m: None, SENSOR_QOS)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


def start_readers(n: int, env: dict) -> list:
    """n processes subscribed to /allegro/joint_states (a graph's policy, recorder and viewer)."""
    return [subprocess.Popen([sys.executable, "-c", READER, str(i)], env=env) for i in range(n)]


def run(seconds: float, load: bool, port: int, rt: bool, n_busy: int = 0, params: tuple[str, ...] = (),
        emu_rt: bool = True, core_only: bool = False, readers: int = 0) -> dict:
    if core_only:
        return run_core(seconds, load, port, rt, n_busy, params, emu_rt)
    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from tactile_iht import constants as C
    from iht_ros.rosutil import COMMAND_QOS, SENSOR_QOS

    env = dict(os.environ)
    procs, emu_log = start_load_and_emulator(load, n_busy, port, emu_rt, env)
    procs.append(start_node(port, rt, params, f"drivers_pd_loop_node_{os.getpid()}.log"))
    procs += start_readers(readers, env)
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
        last, diag = node_diagnostics(diags)
    finally:
        node.destroy_node()
        rclpy.shutdown()
        stop_all(procs)
    keys = ("state", "fault", "fault_after_configure_s", "rate_hz", "period_err_p50_ms", "period_err_p99_ms", "period_err_max_ms", "overruns",
            "ticks", "feedback_gap_p99_ms", "feedback_gap_max_ms", "feedback_gap_longest_ms", "feedback_gap_longest_at_s",
            "feedback_gap_longest_in", "feedback_late",
            "feedback_late_last_ms")
    return {"seconds": seconds, "load": load, "busy": n_busy, "realtime": rt, "emulator_realtime": emu_rt,
            "params": list(params), "core_only": False, "readers": readers,
            **{k: last.get(k) for k in keys}, "emulator_send_gap_ms": emulator_gaps(emu_log), "diagnostics": diag}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--no-load", action="store_true")
    ap.add_argument("--port", type=int, default=43130)
    ap.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO/pinning for the PD threads")
    ap.add_argument("--emu-no-rt", action="store_true", help="the emulator without SCHED_FIFO too")
    ap.add_argument("--busy", type=int, default=0, help="extra unpinned busy processes")
    ap.add_argument("--param", action="append", default=[], help="node parameter name:=value")
    ap.add_argument("--core-only", action="store_true",
                    help="the driver core without ROS in its own process (what the executor costs)")
    ap.add_argument("--readers", type=int, default=0,
                    help="extra processes subscribed to /allegro/joint_states (besides the benchmark's own)")
    ap.add_argument("--core-child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.core_child:
        core_child(a.seconds, a.port, not a.no_rt, tuple(a.param))
        return 0
    code = reexec_in_netns()
    if code is not None:
        return code
    r = run(a.seconds, not a.no_load, a.port, not a.no_rt, a.busy, tuple(a.param), not a.emu_no_rt, a.core_only,
            a.readers)
    print(json.dumps(r, indent=1))
    rate = float(r["rate_hz"] or 0)
    p99 = float(r["period_err_p99_ms"] or 99)
    print(f"PD loop: {rate:.2f} Hz (target 300 +-1 %: {'ok' if abs(rate - 300) <= 3 else 'MISSED'}), "
          f"period error p50 {r['period_err_p50_ms']} / p99 {r['period_err_p99_ms']} / max {r['period_err_max_ms']} ms "
          f"(p99 <= 1 ms: {'ok' if p99 <= 1.0 else 'MISSED'}); feedback gap p99 {r['feedback_gap_p99_ms']} "
          f"max {r['feedback_gap_max_ms']} ms, longest {r['feedback_gap_longest_ms']} ms, late sets "
          f"{r['feedback_late']} (emulator's own send gaps {r['emulator_send_gap_ms']}); "
          f"diagnostics {r['diagnostics']}; state {r['state']} {r['fault']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
