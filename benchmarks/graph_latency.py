"""Latency of the simulated graph in real time (separate processes, as deployed).

    python benchmarks/graph_latency.py [--seconds 30] [--mode tactile|raw] [--checkpoint PATH] [--out DIR]

Measures, over `--seconds` of policy time after the ramp:
- input age at each policy decision: node clock minus the stamp of the freshest joint state and
  tactile sample the policy used (sim time; the node's own per-tick record, policy_node stats_path);
- tick -> command: wall time from the start of the policy tick to the return of the command publish;
- 20 Hz loop jitter: |wall interval between ticks - 50 ms|;
- per-node CPU (% of one core, psutil, sampled every 0.5 s): p50 / p99;
- the rates every topic reached in wall time, and the real-time factor.
Targets (issue 4): input age p99 <= 15 ms, tick -> command p99 <= 3 ms, jitter p99 <= 2 ms.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import numpy as np
import psutil

from iht_bringup.graph import sim_graph
from iht_bringup.graph_monitor import GraphMonitor
from iht_bringup.sim_graph import Supervisor
from tactile_iht import constants as C


def pct(x, qs=(50, 99)) -> dict:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return {f"p{q}": float(np.percentile(x, q)) for q in qs} | {"max": float(x.max()), "n": int(x.size)} if x.size else {}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="policy seconds to measure")
    ap.add_argument("--mode", choices=("tactile", "raw"), default="tactile")
    ap.add_argument("--checkpoint", default="", help="default: the packaged policy, else a random test checkpoint")
    ap.add_argument("--out", default=None, help="folder for logs and graph_latency.json")
    a = ap.parse_args(argv)
    out = Path(a.out or tempfile.mkdtemp(prefix="graph_latency-"))
    out.mkdir(parents=True, exist_ok=True)
    ckpt = a.checkpoint
    if not ckpt:
        from translation_policy.ramp import default_checkpoint_path
        if default_checkpoint_path().is_file():
            ckpt = str(default_checkpoint_path())
        else:
            from tactile_iht.policy import make_test_checkpoint
            ckpt = str(make_test_checkpoint(out / "test_s3.pt"))
    stats = out / "policy_ticks.json"
    procs = sim_graph(a.mode, policy={"checkpoint": ckpt, "stats_path": str(stats), "ramp_s": 1.0, "settle_s": 0.2})
    mon = GraphMonitor("graph_latency_monitor", keep_joints=False).start()
    sup = Supervisor(procs, out / "logs")
    cpu: dict[str, list[float]] = {p.name: [] for p in procs}
    sup.start()
    ps = {r.proc.name: psutil.Process(r.popen.pid) for r in sup.running}
    for p in ps.values():
        p.cpu_percent(None)
    try:
        t_end = time.monotonic() + 90
        while not mon.count(C.TOPIC_POLICY_ACTION):
            sup.check()
            if time.monotonic() > t_end:
                raise SystemExit("the policy never started acting; see " + str(out / "logs"))
            time.sleep(0.1)
        t0 = mon.stamps[C.TOPIC_POLICY_ACTION][0]
        w0 = time.monotonic()
        while mon.sim_time() < t0 + a.seconds:
            time.sleep(0.5)
            sup.check()
            for name, p in ps.items():
                cpu[name].append(p.cpu_percent(None))
        w1 = time.monotonic()
    finally:
        codes = sup.stop()
        mon.stop()
    ticks = json.loads(stats.read_text())
    wall = np.asarray(ticks["wall_s"])
    period = 1.0 / C.POLICY_HZ
    res = {
        "machine": {"cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0]},
        "mode": a.mode, "checkpoint": ckpt, "policy_seconds": a.seconds,
        "real_time_factor": a.seconds / (w1 - w0),
        "joint_age_ms": pct(np.asarray(ticks["joint_age_s"]) * 1e3),
        "tactile_age_ms": pct(np.asarray(ticks["tactile_age_s"]) * 1e3),
        "tick_to_cmd_ms": pct(ticks["tick_to_cmd_ms"]),
        "policy_step_ms": pct(ticks["step_ms"]),
        "jitter_ms": pct(np.abs(np.diff(wall) - period) * 1e3),
        "holds": ticks["holds"],
        "cpu_percent": {n: pct(v) for n, v in cpu.items()},
        "wall_rates_hz": {t: mon.rate(t, w0, w1, clock="recv") for t in (
            C.TOPIC_JOINT_STATES, C.TOPIC_RESKIN_TACTILE if a.mode == "tactile" else C.TOPIC_RESKIN_RAW,
            C.TOPIC_OBJECT_POSE, C.TOPIC_CLOCK, C.TOPIC_JOINT_CMD)},
        "sim_node_diagnostics": mon.diagnostics.get("sim_node: world", {}),
        "exit_codes": codes,
    }
    (out / "graph_latency.json").write_text(json.dumps(res, indent=2))
    f = lambda d: f"p50 {d.get('p50', float('nan')):7.2f}  p99 {d.get('p99', float('nan')):7.2f}  max {d.get('max', float('nan')):7.2f}"
    print(f"graph latency ({a.mode} mode, {a.seconds:g} s of policy time, {os.cpu_count()} CPUs, "
          f"load {res['machine']['load_avg_1m']:.1f}, real-time factor {res['real_time_factor']:.3f})")
    print(f"  joint age at decision   (ms) {f(res['joint_age_ms'])}")
    print(f"  tactile age at decision (ms) {f(res['tactile_age_ms'])}   target p99 <= 15")
    print(f"  tick -> command         (ms) {f(res['tick_to_cmd_ms'])}   target p99 <= 3")
    print(f"  20 Hz jitter            (ms) {f(res['jitter_ms'])}   target p99 <= 2")
    print(f"  policy network step     (ms) {f(res['policy_step_ms'])}")
    for n, d in res["cpu_percent"].items():
        print(f"  CPU {n:15s} (% core) {f(d)}")
    sd = res["sim_node_diagnostics"]
    print(f"  sim_node step + publish (ms) p50 {sd.get('step_ms_p50', 'nan')}  p99 {sd.get('step_ms_p99', 'nan')} "
          f"(last 600 steps), pacing overruns {sd.get('overruns', 'nan')}")
    print("  wall rates (Hz): " + ", ".join(f"{t} {r:.1f}" for t, r in res["wall_rates_hz"].items()))
    print(f"  holds {res['holds']}, exit codes {codes}; full result: {out / 'graph_latency.json'}")
    return 0 if all(c == 0 for c in codes.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
