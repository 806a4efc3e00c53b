"""How fast the mismatch tool's replay diverges on recordings, and what windows do to it
(docs/mismatch.md, "Windowed replay"):

    python benchmarks/mismatch_replay_divergence.py BAG_OR_NPZ... [--windows 0.25,0.5,1,2]

Per recording (analysed with the scene of its object label, as the CLI does without --config):
- the whole replay's reproducibility spread (windows.divergence: replays from initial states
  perturbed within the measurement's uncertainty, their RMS difference from the nominal replay over
  the noise floors), RMS over the recording and at a few times since the start;
- the windowed replay's spread on 2 s probe windows started every 0.5 s (from measured states
  perturbed by their own standard errors): RMS over [0, L] for each window length L;
- the actual residual (recording - replay, x noise, no effect fitted) of the whole replay and of
  windowed replays with each L;
- what `windows.choose` picks for the recording alone.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from tactile_iht.mismatch import windows
from tactile_iht.mismatch.analyze import UNEXPLAINED_RATIO
from tactile_iht.mismatch.bagio import load_any
from tactile_iht.mismatch.fit import Problem
from tactile_iht.mismatch.model import Channel, State
from tactile_iht.mismatch.replay import Replayer
from tactile_iht.sim.scene import SceneConfig


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recordings", nargs="+")
    ap.add_argument("--windows", default="0.25,0.5,1,2", help="window lengths (s) compared")
    a = ap.parse_args(argv)
    Ls = [float(x) for x in a.windows.split(",")]
    for path in a.recordings:
        t0 = time.time()
        rec = load_any(path)
        cfg = SceneConfig(object=rec.meta.get("object", "none") if rec.has_object else "none")
        rep = Replayer(cfg, rec)
        ch = Channel(rep)
        sig = Problem([ch], []).sigma
        whole = windows.divergence(rep, sig, None)
        probe = windows.divergence(rep, sig, windows.PROBE_S)
        print(f"{path}: {rec.duration:.1f} s, starts at the simulator's start: {rep.sim_start}")
        at = [x for x in (0.25, 1.0, 4.0, 8.0, 16.0) if x <= whole.t[-1]]
        for g, s in whole.spread.items():
            pts = " ".join(f"{x:g}s {s[int(round(x / windows.BIN_S)) - 1]:.2f}" for x in at)
            print(f"  whole replay spread {g}: RMS {rms(s):.2f}x noise; at {pts}")
        for g, s in probe.spread.items():
            E = np.sqrt(np.cumsum(s ** 2) / np.arange(1, len(s) + 1))
            pts = " ".join(f"L={L:g} {E[min(len(E), int(round(L / windows.BIN_S))) - 1]:.2f}" for L in Ls)
            print(f"  windowed spread {g} (RMS over [0, L], {probe.starts} probe windows): {pts}")
        res = []
        for L in [None] + Ls:
            rep.set_window(L)
            r = ch.residual(ch.predict(rep.run([State().engine])[0], State()))
            res.append(("whole" if L is None else f"L={L:g}") + " " +
                       " ".join(f"{g} {rms(r[g] / sig[g]):.2f}" for g in r))
        print("  residual x noise (no effect fitted): " + " | ".join(res))
        rep.set_window(None)
        print(f"  auto: {windows.choose([rep], sig, UNEXPLAINED_RATIO).line()}  ({time.time() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
