"""Command-to-torque latency of the deployment path: from a publication on /allegro/joint_cmd
(sensor_msgs/JointState, targets by joint name, COMMAND_QOS, as policy_node publishes it) to the
first CAN torque frame from allegro_node that reflects it. allegro_node runs against the Allegro
emulator (separate processes, python-can udp_multicast in a private network namespace), set up as
in benchmarks/drivers_pd_loop.py (its functions, not a copy).

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/command_latency.py [--steps 120]
        [--busy N] [--no-rt] [--cpu 0] [--dds-rt] [--joint 1] [--amplitude 0.05] [--json out.json]

The probe (this process) publishes a 20 Hz command stream (all joints at the home pose, like a
policy) and, at random times (every 0.3-0.5 s, so at random phases of the 300 Hz PD), a step of
one joint alternating between home +- amplitude; the step message is a stream message, the stream
goes on from it. It records time.time() just before publish(). A second process (SCHED_FIFO 45)
listens on the CAN bus itself (another udp_multicast bus; it never sends) and keeps the kernel receive time
(SO_TIMESTAMPNS, the same clock) and the PWM value of that joint of every torque frame of its
finger. The latency of a step is the first such frame after the publication whose value departs
from the last pre-step frame by more than --threshold-pwm in the step's sign. The driver's target
rate limit (max_target_rate 3 rad/s = 0.01 rad a PD period) makes the first reflecting tick's
change kp * 0.01 rad = 0.03 N*m = 51 PWM whatever the amplitude; the pre-step noise (largest
frame-to-frame change in the 50 ms before each step) is reported beside the threshold.

Decomposition, per step: latency = phase wait (publication -> the first torque frame of the finger
after it, whatever it holds: the wait for the PD grid) + k * PD period (k = ticks between that frame
and the reflecting one: ticks the command missed because its DDS delivery to the node's callback,
plus the lock, had not completed when the tick sampled the command). With random phases the phase
wait is uniform over one period and mean(k) * period estimates the mean DDS delivery (plus the
~0.1-0.3 ms from a tick's sampling of the command to its first frame); the fraction of steps that
caught the first tick, by phase-wait bin, is the distribution of that delivery.
On udp_multicast "one CAN frame" is a loopback sendto (tens of us); a real 1 Mbit/s bus adds
~0.13 ms for an 8-byte frame (the finger's frame is the first of the tick's four).

Default is allegro_node's realtime_priority 50 without pinning (hardware_graph.yaml); --no-rt:
normal scheduling; --cpu N also pins it (drivers_pd_loop.py's real-time case). --busy N adds N
unpinned busy processes. The emulator runs under SCHED_FIFO 40 on the last core, as there.
Prints one JSON object (also to --json) and a summary line; the machine's load average is in it.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import drivers_pd_loop as pdl  # noqa: E402  (the emulator/node/netns set-up)

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
CHANNEL = "239.74.163.2"


def listen_child(port: int, finger: int, joint: int, out: str) -> None:
    """Record (kernel receive time, PWM of `joint`) of every torque frame of `finger` until SIGINT
    or SIGTERM, then write them to `out` (.npy, float64 (n, 2))."""
    import can
    import numpy as np

    from tactile_iht.hw import allegro_can as P
    stop: list[int] = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    bus = can.Bus(interface="udp_multicast", channel=CHANNEL, port=port)
    want = P.can_id(P.MSG_TORQUE + finger)
    rows: list[tuple[float, float]] = []
    print("LISTENING", flush=True)
    while not stop:
        m = bus.recv(timeout=0.1)
        if m is not None and m.arbitration_id == want and not m.is_remote_frame and len(m.data) == 8:
            rows.append((m.timestamp, float(P.decode_int16x4(m.data)[joint])))
    bus.shutdown()
    np.save(out, np.asarray(rows, dtype=np.float64).reshape(-1, 2))


def probe(steps: int, joint: int, amplitude: float, gap: tuple[float, float], seed: int) -> tuple[list, list, int]:
    """The policy stand-in: waits for the node's joint states, settles 1.5 s on the home pose, then
    publishes `steps` steps. Returns the steps [(time.time() before publish, sign)], the node's
    /diagnostics messages and the number of stream messages published."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from iht_ros.rosutil import COMMAND_QOS, SENSOR_QOS
    from tactile_iht import constants as C
    rng = random.Random(seed)
    rclpy.init()
    node = rclpy.create_node("command_latency_probe")
    diags, states = [], []
    node.create_subscription(DiagnosticArray, C.TOPIC_DIAGNOSTICS, diags.append, 10)
    sub = node.create_subscription(JointState, C.TOPIC_JOINT_STATES, lambda m: states.append(1), SENSOR_QOS)
    pub = node.create_publisher(JointState, C.TOPIC_JOINT_CMD, COMMAND_QOS)
    q = C.HOME_POSE.copy()
    out, n_stream = [], 0
    try:
        t0 = time.monotonic()
        while not states and time.monotonic() - t0 < 20:
            rclpy.spin_once(node, timeout_sec=0.05)
        if not states:
            raise RuntimeError("no /allegro/joint_states from allegro_node within 20 s")
        node.destroy_subscription(sub)     # 300 Hz callbacks the probe does not need
        now = time.monotonic()
        next_stream, next_step, sign = now, now + 1.5, 1.0
        t_end = float("inf")
        while now < t_end:
            now = time.monotonic()
            if now >= next_step:
                q[joint] = C.HOME_POSE[joint] + sign * amplitude
                msg = JointState(name=list(C.JOINT_NAMES), position=q.tolist())
                t = time.time()
                pub.publish(msg)
                out.append((t, sign))
                sign = -sign
                next_step = now + rng.uniform(*gap)
                next_stream = now + 0.05
                if len(out) == steps:     # the stream goes on to one more diagnostics message
                    t_end, next_step = now + 1.2, float("inf")
            elif now >= next_stream:
                pub.publish(JointState(name=list(C.JOINT_NAMES), position=q.tolist()))
                n_stream += 1
                next_stream += 0.05
            rclpy.spin_once(node, timeout_sec=0.0)
            time.sleep(max(0.0, min(min(next_step, next_stream) - time.monotonic(), 0.005)))
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return out, diags, n_stream + len(out)


def analyse(frames, steps: list, threshold: float, period: float) -> dict:
    """Match every step to its first reflecting torque frame (see the module docstring)."""
    import numpy as np
    ts, v = frames[:, 0], frames[:, 1]
    lat, wait, k, noise, missed = [], [], [], [], 0
    for t_pub, sign in steps:
        i0 = int(np.searchsorted(ts, t_pub, side="right"))
        if i0 == 0 or i0 >= len(ts):
            missed += 1
            continue
        pre = v[i0 - 1]
        w = (ts >= t_pub - 0.05) & (ts <= t_pub)
        if w.sum() > 1:
            noise.append(float(np.abs(np.diff(v[w])).max()))
        j = i0
        while j < len(ts) and ts[j] < t_pub + 0.5 and not sign * (v[j] - pre) > threshold:
            j += 1
        if j >= len(ts) or ts[j] >= t_pub + 0.5:
            missed += 1
            continue
        lat.append(ts[j] - t_pub)
        wait.append(ts[i0] - t_pub)
        k.append(j - i0)
    lat, wait, k = (np.asarray(x, dtype=np.float64) for x in (lat, wait, k))

    def pct(x):
        return {f"p{p}": round(1e3 * float(np.percentile(x, p)), 3) for p in (50, 95, 99)} | {
            "max": round(1e3 * float(x.max()), 3), "mean": round(1e3 * float(x.mean()), 3), "min": round(1e3 * float(x.min()), 3)}
    if not lat.size:
        return {"steps": len(steps), "matched": 0, "unmatched": missed}
    tick_gaps = np.diff(ts)
    bins = np.arange(0.0, period + 0.5e-3, 0.5e-3)
    first_tick = {}
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = (wait >= lo) & (wait < hi)
        if sel.any():
            first_tick[f"{1e3 * lo:.1f}-{1e3 * hi:.1f}"] = f"{int((k[sel] == 0).sum())}/{int(sel.sum())}"
    return {
        "steps": len(steps), "matched": int(lat.size), "unmatched": missed,
        "latency_ms": pct(lat), "phase_wait_ms": pct(wait),
        "ticks_missed": {str(n): int((k == n).sum()) for n in range(int(k.max()) + 1)},
        "missed_ticks_ms_mean": round(1e3 * period * float(k.mean()), 3),
        "fraction_phase_wait": round(float(wait.mean() / lat.mean()), 3),
        "fraction_missed_ticks": round(float(period * k.mean() / lat.mean()), 3),
        "first_tick_by_phase_wait_ms": first_tick,
        "pre_step_noise_pwm_max": max(noise) if noise else None, "threshold_pwm": threshold,
        "frame_holes": int((tick_gaps > 2 * period).sum()),
        "tick_gap_ms": {"p50": round(1e3 * float(np.median(tick_gaps)), 3),
                        "p99": round(1e3 * float(np.percentile(tick_gaps, 99)), 3),
                        "max": round(1e3 * float(tick_gaps.max()), 3)},
    }


def run(a) -> dict:
    import numpy as np

    from tactile_iht import constants as C
    env = dict(os.environ)
    load0 = os.getloadavg()
    procs, emu_log = pdl.start_load_and_emulator(False, a.busy, a.port, True, env)
    frames_path = f"/tmp/command_latency_frames_{os.getpid()}.npy"
    # The listener is measurement equipment, like the emulator: SCHED_FIFO 45 (below the node's 49/50),
    # or a loaded machine starves it and the kernel drops frames from its socket (holes of 1 s seen).
    listener = subprocess.Popen(["chrt", "-f", "45", sys.executable, os.path.abspath(__file__), "--listen-child", "--port", str(a.port),
                                 "--joint", str(a.joint), "--out", frames_path], env=env,
                                stdout=subprocess.PIPE, text=True)
    procs.append(listener)
    listener.stdout.readline()      # "LISTENING": the bus is open before the node starts
    rt = not a.no_rt
    procs.append(pdl.start_node(a.port, rt, tuple(a.param), f"command_latency_node_{os.getpid()}.log",
                                cpu=a.cpu if a.cpu >= 0 else None,
                                prefix=("chrt", "-f", "49") if a.dds_rt else ()))
    try:
        steps, diags, n_msgs = probe(a.steps, a.joint, a.amplitude, (a.gap_min, a.gap_max), a.seed)
    finally:
        load1 = os.getloadavg()
        pdl.stop_all(procs)
    frames = np.load(frames_path)
    os.unlink(frames_path)
    last, diag = pdl.node_diagnostics(diags)
    r = analyse(frames, steps, a.threshold_pwm, 1.0 / C.PD_HZ)
    keys = ("state", "fault", "rate_hz", "torque_frames", "period_err_p99_ms", "overruns", "feedback_late", "feedback_gap_longest_ms",
            "rejected_commands")
    return {"realtime": rt, "dds_rt": a.dds_rt, "cpu": a.cpu, "busy": a.busy, "joint": C.JOINT_NAMES[a.joint], "amplitude_rad": a.amplitude,
            "commands_published": n_msgs, "torque_frames_seen": int(len(frames)),
            "loadavg_start": [round(x, 2) for x in load0], "loadavg_end": [round(x, 2) for x in load1], **r,
            "node": {k: last.get(k) for k in keys}, "diagnostics": diag,
            "emulator_send_gap_ms": pdl.emulator_gaps(emu_log)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--busy", type=int, default=0, help="extra unpinned busy processes")
    ap.add_argument("--no-rt", action="store_true", help="allegro_node with normal scheduling")
    ap.add_argument("--cpu", type=int, default=-1, help="with real time, also pin allegro_node to this CPU")
    ap.add_argument("--dds-rt", action="store_true",
                    help="start allegro_node under chrt -f 49: the threads rclpy.init creates (DDS's) at the executor's level")
    ap.add_argument("--joint", type=int, default=1, help="CAN index of the stepped joint (finger = joint // 4)")
    ap.add_argument("--amplitude", type=float, default=0.05, help="step: home +- this, rad")
    ap.add_argument("--threshold-pwm", type=float, default=20.0)
    ap.add_argument("--gap-min", type=float, default=0.3)
    ap.add_argument("--gap-max", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--port", type=int, default=43150)
    ap.add_argument("--param", action="append", default=[], help="node parameter name:=value")
    ap.add_argument("--json", default="", help="also write the result here")
    ap.add_argument("--listen-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default="", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.listen_child:
        listen_child(a.port, a.joint // 4, a.joint % 4, a.out)
        return 0
    code = pdl.reexec_in_netns()
    if code is not None:
        return code
    r = run(a)
    print(json.dumps(r, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(r, f, indent=1)
    L = r.get("latency_ms", {})
    print(f"command-to-torque ({'SCHED_FIFO 50' if r['realtime'] else 'normal scheduling'}, busy {r['busy']}, load "
          f"{r['loadavg_start']}): {r['matched']}/{r['steps']} steps, p50 {L.get('p50')} p95 {L.get('p95')} "
          f"p99 {L.get('p99')} max {L.get('max')} ms; phase wait mean {r.get('phase_wait_ms', {}).get('mean')} ms "
          f"({r.get('fraction_phase_wait')} of the mean), missed ticks {r.get('ticks_missed')}; node {r['node']['state']} "
          f"{r['node']['fault']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
