"""The gap the drivers add: the same policy and seeds at the topic level (`sim_graph --mode raw`:
sim_node + binarizer_node + policy_node, PD inside MuJoCo) and at the wire level (`sim_graph
--wire`: the hardware graph against wire_world_node, PD in allegro_node over CAN), each with
--record. Per run, from the bag over the episode: translation (max distance along +y), success,
drop, time to the maximum, the binarizer's agreement with the skin model's clean signs
(/reskin/tactile against /sim/reskin/model_tactile, nearest earlier model sample), the world's
real-time factor, and at the wire level allegro_node's PD loop (rate, period error p50/p99/max
from its /diagnostics) and feedback gaps.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/wire_vs_topic.py --seeds 0 1 2 [--episode-s 20]
        [--out runs/wire_vs_topic] [--only wire|topic] [--param allegro_node.driver_process:=false] [--analyze DIR ...]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
MODEL = "/sim/reskin/model_tactile"


def agreement(bag, t0: float, t1: float) -> dict:
    """Per-axis fraction of taxel samples where the binarizer's sign equals the skin model's clean
    sign for the newest model sample at or before it (<= 20 ms earlier), and the count of matches."""
    from tactile_iht import constants as C
    tac, mod = bag[C.TOPIC_RESKIN_TACTILE], bag[MODEL]
    ts, tm = tac.stamp, mod.stamp
    k = (ts >= t0) & (ts <= t1)
    a, m = tac.field("sx", "sy", "sz")[k], mod.field("sx", "sy", "sz")
    j = np.searchsorted(tm, ts[k] + 1e-6) - 1
    ok = (j >= 0) & (ts[k] - tm[np.clip(j, 0, None)] <= 0.02)
    eq = a[ok] == m[j[ok]]
    return {"samples": int(ok.sum()), **{ax: float(eq[..., i].mean()) for i, ax in enumerate("xyz")}}


def analyze(out: Path) -> dict:
    from tactile_iht import constants as C
    from tactile_iht.io import read_bag
    s = json.loads((out / "summary.json").read_text())
    r = {"run": out.name, "mode": s["mode"], "exit": s["exit_codes"], "errors": s["errors"]}
    m = s.get("metrics") or {}
    r.update({k: m.get(k) for k in ("max_distance_m", "final_distance_m", "success", "dropped", "drop_time_s",
                                     "time_to_max_s", "time_to_goal_s")})
    t0, t1 = s.get("policy_first_action_s"), s.get("episode_end_s")
    if t0 is None:
        return r
    bag = read_bag(out / "bag")
    r["agreement"] = agreement(bag, t0, t1)
    pose = bag[C.TOPIC_OBJECT_POSE]
    k = (pose.stamp >= t0) & (pose.stamp <= t1)
    if s["mode"] == "wire":
        log = (out / "logs" / "wire_world_node.log").read_text()
        mm = re.search(r"real-time factor ([\d.]+), step p50/p99 ([\d.]+)/([\d.]+) ms", log)
        r["realtime_factor"] = float(mm.group(1)) if mm else None
        r["world_step_ms_p50_p99"] = [float(mm.group(2)), float(mm.group(3))] if mm else None
        d = bag.diagnostics()
        name = next((n for n in d.names() if "allegro_node" in n), None)
        if name:
            pd = {}
            for key in ("rate_hz", "period_err_p50_ms", "period_err_p99_ms", "period_err_max_ms", "feedback_gap_p99_ms",
                        "feedback_gap_max_ms", "feedback_late"):
                tr, v = d.value(name, key)
                pd[key] = float(v[-1]) if v.size else None
            _, lv = d.level(name)
            pd["levels"] = {lvl: int((lv == i).sum()) for i, lvl in enumerate(("ok", "warn", "error"))}
            r["pd_loop"] = pd
    else:   # sim time stamps: real-time factor = stamp span / receipt span of the recorder
        st, rv = pose.stamp[k], pose.recv[k]
        r["realtime_factor"] = float((st[-1] - st[0]) / (rv[-1] - rv[0])) if len(st) > 2 else None
    return r


def run_one(mode: str, seed: int, episode_s: float, out: Path, port: int, extra: list[str]) -> Path:
    run = out / f"{mode}_seed{seed}"
    from iht_bringup.wire_graph import MODEL_SIGNS, recorder_topics
    args = (["--wire", "--can-port", str(port)] if mode == "wire" else
            ["--mode", "raw", "--param", f"recorder_node.topics:=[{','.join(recorder_topics() + [MODEL_SIGNS])}]"])
    cmd = [sys.executable, "-m", "iht_bringup.sim_graph", *args, "--seed", str(seed), "--episode-s", str(episode_s),
           "--record", "--out", str(run), *(extra if mode == "wire" else [])]
    t = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=episode_s * 4 + 180)
    (out / f"{run.name}.console.txt").write_text(p.stdout + p.stderr)
    print(f"{run.name}: exit {p.returncode} after {time.monotonic() - t:.0f} s; "
          f"{(p.stdout.strip().splitlines() or ['(no output)'])[-1]}", flush=True)
    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episode-s", type=float, default=20.0)
    ap.add_argument("--out", default="runs/wire_vs_topic")
    ap.add_argument("--only", choices=("wire", "topic"), default=None)
    ap.add_argument("--port", type=int, default=43150)
    ap.add_argument("--analyze", nargs="*", default=None, help="only analyze these run folders")
    ap.add_argument("--fault", action="append", default=[], help="wire-level device fault (sim_graph --fault)")
    ap.add_argument("--param", action="append", default=[],
                    help="node parameter for the wire-level runs (sim_graph --param, e.g. allegro_node.driver_process:=false)")
    a = ap.parse_args()
    out = Path(a.out)
    if a.analyze is not None:
        runs = [Path(p) for p in a.analyze]
    else:
        out.mkdir(parents=True, exist_ok=True)
        extra = [x for f in a.fault for x in ("--fault", f)] + [x for q in a.param for x in ("--param", q)]
        runs = [run_one(mode, seed, a.episode_s, out, a.port, extra) for seed in a.seeds
                for mode in (("topic", "wire") if a.only is None else (a.only,))]
    results = []
    for run in runs:
        try:
            results.append(analyze(run))
        except Exception as e:  # noqa: BLE001 (a failed run is a row with its error)
            results.append({"run": run.name, "error": repr(e)})
        print(json.dumps(results[-1]), flush=True)
    if a.analyze is None:
        (out / "results.json").write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
