"""Probe: does a contact recording's replay explain it once the object's initial position is
fitted as a nuisance parameter, and for which effects?

python benchmarks/mismatch_initial_state_probe.py [--case 807|805] [--maxfev 80]

Generates the benchmark's held-out recording of one contact COM case (same generator and seed as
benchmarks/mismatch_benchmark.py). Then, for each candidate set of engine parameters, it fits the
object's initial position offset (3 numbers, in 10 um units) to that recording alone. The fit is
Nelder-Mead from 5 starts, with a 20 um simplex: the residual is rough below about 5 um, so a
finite-difference Jacobian does not work here. It prints the normalised residual RMS per group
(1 = noise). The candidates are the no-effect model, the truth, the estimates the tool gives
today, and nearby values. The effect parameters are given, not fitted. Each line costs about 400
rollouts of the 5 s recording (about 30 s here). docs/mismatch.md, session 6 item 5, has the
measured table.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
import numpy as np
from scipy.optimize import minimize

from tactile_iht.mismatch.fit import Problem
from tactile_iht.mismatch.model import Channel, State
from tactile_iht.mismatch.replay import EngineParams, Replayer
from tactile_iht.mismatch.synthetic import generate
from tactile_iht.sim.scene import SceneConfig

UNIT = 1e-5                                      # m per fitted unit
STARTS = ([0, 0, 0], [3, 0, 0], [-3, 0, 0], [0, 3, 0], [0, -3, 0])


def com(*mm) -> dict:
    return {"com_offset": np.array(mm, float) * 1e-3}


CASES = {
    # truth COM x 8 mm; the tool says nothing_detected (session 6 benchmark)
    807: ([0.008, 0.0, 0.0], [("no effect", {}), ("truth: COM (8, 0, 0) mm", com(8, 0, 0)),
                              ("COM (0, -2.77, 0) mm", com(0, -2.77, 0)), ("COM (6.4, 0, 0) mm", com(6.44, 0, 0)),
                              ("COM (4, 0, 0) mm", com(4, 0, 0)), ("COM (12, 0, 0) mm", com(12, 0, 0)),
                              ("COM (0, 0, 7.4) mm", com(0, 0, 7.42)), ("object mass x1.1", {"mass_scale": 1.1}),
                              ("object mass x0.9", {"mass_scale": 0.9}), ("tilt about x +0.02", {"tilt": np.array([0.02, 0])}),
                              ("tilt about y -0.02", {"tilt": np.array([0, -0.02])})]),
    # truth COM z (along the cylinder) 15 mm; the tool says tilt or object mass (ambiguous)
    805: ([0.0, 0.0, 0.015], [("no effect", {}), ("truth: COM (0, 0, 15) mm", com(0, 0, 15)),
                              ("tool's COM (-0.9, -0.5, 30) mm", com(-0.9, -0.5, 30)),
                              ("tool's tilt (0.0097, -0.039)", {"tilt": np.array([0.0097, -0.039])}),
                              ("tool's object mass x1.021", {"mass_scale": 1.021})]),
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", type=int, choices=sorted(CASES), default=807)
    ap.add_argument("--maxfev", type=int, default=80, help="Nelder-Mead evaluations per start")
    args = ap.parse_args()
    c, candidates = CASES[args.case]
    held, _ = generate("contact", {"com_offset": {"c": c}}, args.case + 5000, 5.0, "task", name=f"c{args.case}_held")
    chan = Channel(Replayer(SceneConfig(object=held.meta["object"]), held))
    prob = Problem([chan], [])                   # noise scales from the no-effect replay, as the tool's
    a = 1 + chan.rep.idx.obj_qpos

    def blocks(u, eng: EngineParams):
        s0 = chan.rep.state0.copy()
        s0[a:a + 3] += np.asarray(u) * UNIT
        st = State(engine=eng)
        return prob.blocks(chan, chan.rep.run([eng], s0[None])[0], st)

    def energy(u, eng):
        return float(sum(np.sum(v ** 2) for v in blocks(u, eng).values()))

    print(f"case {args.case}: held-out recording, truth COM {np.array(c) * 1e3} mm")
    print("| engine parameters | fitted initial offset (um) | joints | object | tactile (x noise) |")
    print("|---|---|---|---|---|")
    t0 = time.time()
    for label, kw in candidates:
        eng = EngineParams(**kw)
        best = None
        for x0 in STARTS:
            x0 = np.array(x0, float)
            r = minimize(energy, x0, args=(eng,), method="Nelder-Mead",
                         options=dict(initial_simplex=x0 + np.vstack([np.zeros(3), 2 * np.eye(3)]),
                                      maxfev=args.maxfev, xatol=0.1, fatol=1.0))
            best = r if best is None or r.fun < best.fun else best
        rms = {g: float(np.sqrt(np.mean(v ** 2))) for g, v in blocks(best.x, eng).items()}
        off = ", ".join(f"{v:.0f}" for v in best.x * UNIT * 1e6)
        print(f"| {label} | ({off}) | {rms['q']:.2f} | {rms['obj']:.2f} | {rms['tac']:.2f} |", flush=True)
    print(f"({time.time() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
