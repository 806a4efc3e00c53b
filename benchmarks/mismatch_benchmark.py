"""Benchmark of the mismatch tool on generated "real" recordings with concealed effects.

python benchmarks/mismatch_benchmark.py [--quick] [--budget-s 1150] [--out DIR]

Each case: a training excitation recording and a held-out task-like recording (different command
seed) from tactile_iht.mismatch.synthetic; labels are written to a separate folder the analysis
never reads; the tool sees only the recordings (npz, same arrays as a bag read). Prints a
Markdown table: top-1 accuracy, false positives on clean data, parameter error, held-out residual
reduction, out-of-library abstention, runtime per 60 s of recording.

Graph recordings (`--cases 'graph/*'`, issue 17 item 8): bags recorded through the real graph
(`python -m iht_bringup.sim_graph --fast --record`, the packaged trained policy acting) with the
concealed effect injected into sim_node as a hand-written overlay YAML (simulator parameters:
`sim.overlay`, never the tool's candidate code) or a scene parameter (`--tilt`); two seeds give the
training and held-out bags. The overlays and truth go to labels/ (the analysis never reads it), the
bags to graph/ under --out, reused by a later run with the same --out when recorded with the same
sim_graph command and overlay (the key does not include the code: after changing the simulator or
the policy, use a new --out).
Scored by the same code as the generated cases, with the full library; their metrics are a
separate table.
"""
from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
import numpy as np

from tactile_iht import constants as C
from tactile_iht.mismatch.analyze import analyze
from tactile_iht.mismatch.recording import Recording
from tactile_iht.mismatch.synthetic import FLEX, generate, write_labels
from tactile_iht.sim.scene import SceneConfig

FREE_SINGLE = {
    "coulomb": [{"Fc": 0.01}, {"Fc": 0.03}, {"Fc": 0.06}],
    "viscous": [{"b": 0.01}, {"b": 0.03}, {"b": 0.08}],
    "torque_scale": [{"s": 0.85}, {"s": 0.7}, {"s": 1.3}],
    "backlash": [{"beta": 0.01}, {"beta": 0.02}, {"beta": 0.04}],
    "tilt": [{"ax": 0.1, "ay": 0.0}, {"ax": 0.2, "ay": 0.0}, {"ax": 0.35, "ay": 0.1}],
    # a calibration error on the flexion joints (issue 17 item 6)
    "encoder_offset": [{"o": 0.02}, {"o": 0.05}, {"o": -0.1}],
}
PAIRS = [{"coulomb": {"Fc": 0.03}, "tilt": {"ax": 0.2, "ay": 0.0}},
         {"viscous": {"b": 0.03}, "torque_scale": {"s": 0.7}},
         {"actuation_delay": {"d": 0.03}, "coulomb": {"Fc": 0.03}}]   # issue 17 item 6
OOL = [{"joint_stiffness": {"k": 0.05}}, {"cogging": {"a": 0.02, "n": 24}}]
CONTACT_SINGLE = [{"actuation_delay": {"d": 0.03}}, {"taxel_crosstalk": {"c": 0.3}}, {"contact_friction": {"mu": 0.3}}]
CONTACT_MORE = [{"sensor_delay": {"d": 0.03}}, {"saturation": {"L": 3e-5}}, {"sensor_hysteresis": {"h": 2e-6}},
                {"drift": {"rate": 5e-7}}, {"object_mass": {"scale": 2.0}}, {"com_offset": {"c": [0.0, 0.0, 0.015]}},
                {"internal_mass": {"m": 0.03, "f": 4.0}},
                # COM across the cylinder (x, y: the gravity torque on the grasp changes with it); the one
                # above is along its axis (z), which this grasp hardly feels (session 4)
                {"com_offset": {"c": [0.008, 0.0, 0.0]}}, {"com_offset": {"c": [0.0, 0.008, 0.0]}}]
# "wide": the same grasp with 2.5x the command amplitude about it (the excitation the tool's
# report asks for when the object barely moves), every candidate fitted: object-side effects
# identified, not only abstained on.
WIDE = [{"object_mass": {"scale": 2.0}}, {"com_offset": {"c": [0.0, 0.0, 0.015]}}, {}]
WIDE_AMP = 0.3
# Candidates on contact recordings: the joint-side friction/gain/backlash fits are left to the
# free-motion cases (runtime). internal_mass was missing here although a contact case conceals it,
# so the benchmark could not name it (added in session 3).
CONTACT_LIBRARY = ["actuation_delay", "sensor_delay", "tilt", "object_mass", "com_offset", "internal_mass",
                   "contact_friction", "taxel_crosstalk", "sensor_hysteresis", "drift", "saturation"]

# Graph recordings (issue 17 item 8): (effects, training seed; the held-out bag is seed + 1). Same
# effect and parameter names as the generated cases (so `estimate` scores them), injected into
# sim_node by `graph_overlay` on the flexion joints FLEX, as the generator does.
GRAPH = [({}, 0), ({}, 2), ({}, 4),
         ({"coulomb": {"Fc": 0.03}}, 10), ({"viscous": {"b": 0.03}}, 12), ({"torque_scale": {"s": 0.7}}, 14),
         ({"object_mass": {"scale": 2.0}}, 16), ({"tilt": {"ax": float(-np.deg2rad(10.0)), "ay": 0.0}}, 18),
         ({"actuation_delay": {"d": 0.03}}, 20), ({"sensor_delay": {"d": 0.03}}, 22),
         ({"backlash": {"beta": 0.02}}, 24), ({"contact_friction": {"mu": 0.3}}, 26),
         ({"com_offset": {"c": [0.008, 0.0, 0.0]}}, 28), ({"internal_mass": {"m": 0.03, "f": 4.0}}, 30),
         # the policy rolls the cylinder about its axis (object z): gravity stays in the object's x-y
         # plane, so an offset along z is across gravity all the time, one along x mostly along it
         ({"com_offset": {"c": [0.0, 0.0, 0.008]}}, 32)]
GRAPH_EPISODE_S = 6.0


def estimate(a, name: str, truth: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """(estimate, truth) of the effect's main parameter; a vector for tilt and the COM offset. For a
    COM offset whose component along gravity the tool reports as not identified, both are the
    components across gravity (what the tool claims)."""
    e, s = a.state.engine, a.state.sensor
    f = FLEX
    if name == "com_offset":
        est, tru = np.asarray(e.com_offset, float), np.asarray(truth.get("c", [0, 0, 0]), float)
        along = [x["not_identified"] for acc in a.accepted for x in acc["effects"]
                 if x["effect"] == name and "not_identified" in x]
        if along:
            g = np.asarray(along[0]["direction"], float)
            P = np.eye(3) - np.outer(g, g)
            est, tru = P @ est, P @ tru
        return est, tru
    if name == "tilt":
        return np.asarray(e.tilt, float), np.array([truth.get("ax", 0.0), truth.get("ay", 0.0)])
    table = {"coulomb": (np.mean(e.coulomb[f]), truth.get("Fc")), "viscous": (np.mean(e.viscous[f]), truth.get("b")),
             "torque_scale": (np.mean(e.torque_scale[f]), truth.get("s")),
             "backlash": (np.mean(s.backlash[f]), truth.get("beta")),
             "encoder_offset": (np.mean(e.encoder_offset[f]), truth.get("o")),
             "actuation_delay": (e.act_delay, truth.get("d")), "sensor_delay": (s.sensor_delay, truth.get("d")),
             "taxel_crosstalk": (s.crosstalk, truth.get("c")),
             "saturation": (1 / s.inv_saturation if s.inv_saturation > 0 else np.inf, truth.get("L")),
             "contact_friction": (e.pad_friction or 1.0, truth.get("mu")),
             "sensor_hysteresis": (s.hysteresis, truth.get("h")), "drift": (s.drift, truth.get("rate")),
             "object_mass": (e.mass_scale, truth.get("scale")),
             "internal_mass": (e.internal_mass, truth.get("m"))}
    if name not in table or table[name][1] is None:
        return None
    return np.atleast_1d(float(table[name][0])), np.atleast_1d(float(table[name][1]))


def cases(quick: bool):
    """Ordered so that a time budget cuts the least informative cases last: typical magnitudes,
    clean, out-of-library and contact cases first, then the other magnitudes, then pairs."""
    out = []
    for name, ps in FREE_SINGLE.items():
        out.append(("single", "free", {name: ps[1]}, 110 + len(out)))
    for k in range(1 if quick else 3):
        out.append(("clean", "free", {}, 300 + k))
    out += [("ool", "free", p, 500 + i) for i, p in enumerate(OOL[: 1 if quick else 2])]
    out += [("single", "contact", p, 600 + i) for i, p in enumerate(CONTACT_SINGLE[: 1 if quick else 3])]
    if quick:
        return out
    out.append(("clean", "contact", {}, 700))
    for m in (0, 2):
        for name, ps in FREE_SINGLE.items():
            out.append(("single", "free", {name: ps[m]}, 200 + 10 * m + len(out)))
    out += [("pair", "free", p, 400 + i) for i, p in enumerate(PAIRS)]
    out += [("single", "contact", p, 800 + i) for i, p in enumerate(CONTACT_MORE)]
    out += [("single" if p else "clean", "wide", p, 900 + i) for i, p in enumerate(WIDE)]
    out += [("single" if p else "clean", "graph", p, seed) for p, seed in GRAPH]
    return out


def case_id(kind: str, scen: str, eff: dict, seed: int) -> str:
    """kind/scenario/effects/seed, e.g. single/contact/sensor_delay/800 (what --cases matches);
    graph recordings graph/kind/effects/seed, e.g. graph/single/coulomb/10, graph/clean/clean/0."""
    if scen == "graph":
        return f"graph/{kind}/{'+'.join(eff) or 'clean'}/{seed}"
    return f"{kind}/{scen}/{'+'.join(eff) or 'clean'}/{seed}"


def select(todo: list, patterns: list[str] | None) -> list:
    """The cases whose id matches one of the shell-style patterns (all when none given)."""
    if not patterns:
        return todo
    return [c for c in todo if any(fnmatch.fnmatchcase(case_id(*c), p) for p in patterns)]


def graph_overlay(eff: dict) -> tuple[dict, list[str]]:
    """The concealed effects as sim_node sees them: (overlay dict for `sim_graph --overlay`, i.e.
    `sim.overlay`'s simulator parameters, written as a user would by hand; extra sim_graph arguments:
    the tilt is the scene's own --tilt). Per-joint effects on the flexion joints FLEX."""
    J = [C.JOINT_NAMES[i] for i in FLEX]
    eng, obj, sen, args = {}, {}, {}, []
    for name, p in eff.items():
        if name == "coulomb":
            eng["frictionloss"] = {j: p["Fc"] for j in J}
        elif name == "viscous":
            eng["damping_add"] = {j: p["b"] for j in J}
        elif name == "torque_scale":
            eng["torque_scale"] = {j: p["s"] for j in J}
        elif name == "actuation_delay":
            eng["command_delay_s"] = p["d"]
        elif name == "object_mass":
            obj["mass_scale"] = p["scale"]
        elif name == "com_offset":
            obj["com_offset"] = list(p["c"])
        elif name == "contact_friction":
            obj["pad_friction"] = p["mu"]
        elif name == "internal_mass":
            obj["internal_mass"] = {"mass_kg": p["m"], "freq_hz": p["f"]}
        elif name == "sensor_delay":
            sen["joint_state_delay_s"] = p["d"]
        elif name == "backlash":
            sen["backlash_rad"] = {j: p["beta"] for j in J}
        elif name == "tilt":   # scene.gravity_vector(t) is the tool's tilt (ax, ay) = (-t, 0)
            if p.get("ay", 0.0):
                raise ValueError("graph tilt: only about world x (--tilt)")
            args += ["--tilt", f"{-np.rad2deg(p['ax']):.6f}"]
        else:
            raise ValueError(f"graph case: no simulator parameter for {name!r}")
    ov = {"mismatch_overlay": 1, **({"engine": eng} if eng else {}), **({"object": obj} if obj else {}),
          **({"sensor": sen} if sen else {})}
    return ov, args


def record_graph(root: Path, eff: dict, seed: int) -> tuple[Path, Path]:
    """Training (seed) and held-out (seed + 1) bags recorded through the graph with the effects
    injected; kept under root/graph/ and reused when recorded with the same command and overlay."""
    import yaml
    ov, extra = graph_overlay(eff)
    ov_path = root / "labels" / f"g{seed}_overlay.yaml"   # the analysis never reads labels/
    ov_path.write_text(yaml.safe_dump(ov, sort_keys=False))
    (root / "labels" / f"g{seed}.json").write_text(json.dumps({"effects": eff, "overlay": ov, "sim_graph_args": extra}))
    bags = []
    for role, s in (("train", seed), ("held", seed + 1)):
        cmd = [sys.executable, "-m", "iht_bringup.sim_graph", "--fast", "--record", "--episode-s", str(GRAPH_EPISODE_S),
               "--seed", str(s), *extra, *(["--overlay", str(ov_path)] if len(ov) > 1 else [])]
        key = hashlib.sha1(json.dumps([cmd[1:], ov]).encode()).hexdigest()[:10]
        out = root / "graph" / f"g{seed}_{role}_{key}"
        if not (out / "bag" / "metadata.yaml").exists():
            for attempt in (1, 2):   # a graph that failed (a stall on a loaded machine) is run once more
                shutil.rmtree(out, ignore_errors=True)
                out.parent.mkdir(parents=True, exist_ok=True)
                r = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, timeout=600,
                                   env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
                (root / "graph" / f"g{seed}_{role}_{key}.log").write_text(r.stdout + r.stderr)
                if r.returncode == 0 and (out / "bag" / "metadata.yaml").exists():
                    break
            else:
                raise RuntimeError(f"sim_graph failed twice for graph case seed {s}: {(r.stdout + r.stderr)[-600:]}")
        bags.append(out / "bag")
    return bags[0], bags[1]


def make_recordings(root: Path, scen: str, eff: dict, seed: int):
    """(training, held-out Recording, SceneConfig for the analysis, candidate library or None = all)."""
    if scen == "graph":
        from tactile_iht.mismatch.bagio import from_bag
        b1, b2 = record_graph(root, eff, seed)
        tr, ho = from_bag(b1), from_bag(b2)
        return tr, ho, SceneConfig(object=tr.meta["object"]), None   # the object label only (as the CLI), untilted
    dur, hdur = (12.0, 6.0) if scen == "free" else (8.0, 5.0)
    truth_scen, amp = ("contact", WIDE_AMP) if scen == "wide" else (scen, None)
    tr, lab = generate(truth_scen, eff, seed, dur, "excite", name=f"c{seed}_train", amp=amp)
    ho, _ = generate(truth_scen, eff, seed + 5000, hdur, "task", name=f"c{seed}_held", amp=amp)
    write_labels(root / "labels" / f"c{seed}.json", lab)       # the tool never reads this folder
    p1 = tr.save(root / "recordings" / f"c{seed}_train.npz")
    p2 = ho.save(root / "recordings" / f"c{seed}_held.npz")
    tr, ho = Recording.load(p1), Recording.load(p2)
    return tr, ho, SceneConfig(object=tr.meta["object"]), CONTACT_LIBRARY if scen == "contact" else None


def score(kind: str, scen: str, eff: dict, seed: int, a, rt: float, rec_s: float) -> dict:
    """One result row from an analysis (every case family alike)."""
    acc = [e["effect"] for x in a.accepted for e in x["effects"]]
    top1 = acc[0] if acc else None
    truth = list(eff)
    b, f = a.residual["before"]["held"], a.residual["after"]["held"]
    red = {g: 1 - (f[g] ** 2 - 1) / (b[g] ** 2 - 1) if b[g] ** 2 > 1.5 else None for g in b}
    raw_red = 1 - np.sqrt(sum(f[g] ** 2 for g in f) / sum(b[g] ** 2 for g in b))
    row = {"kind": kind, "scenario": scen, "truth": truth, "params": eff, "top1": top1, "accepted": acc,
           "verdict": a.verdict, "runtime_s": rt, "rec_s": rec_s,
           "held_excess_reduction": red, "held_rms_reduction": float(raw_red), "id": case_id(kind, scen, eff, seed),
           "ambiguous": [x.get("alternatives", []) for x in a.ambiguous],
           "ambiguous_entries": a.ambiguous, "unchecked": a.unchecked, "unidentifiable": a.unidentifiable,
           "unexplained_groups": [u["group"] for u in a.unexplained], "replay": a.replay.get("line"),
           "residual": a.residual, "candidates": a.candidates,
           "accepted_summaries": a.accepted, "warnings": a.warnings}
    if kind == "single" and top1 == truth[0]:
        est = estimate(a, top1, eff[top1])
        if est:
            row["param_est"], row["param_true"] = est[0].tolist(), est[1].tolist()
            row["param_err"] = float(np.linalg.norm(est[0] - est[1]) / np.linalg.norm(est[1]))
    if kind == "pair":   # each concealed effect's parameter (a delay under either name: the name may be ambiguous)
        errs_p = {}
        for nm in truth:
            est = estimate(a, nm, eff[nm])
            if nm in ("actuation_delay", "sensor_delay"):
                v = max(a.state.engine.act_delay, a.state.sensor.sensor_delay)
                est = (np.atleast_1d(v), np.atleast_1d(eff[nm]["d"]))
            if est:
                errs_p[nm] = float(np.linalg.norm(est[0] - est[1]) / np.linalg.norm(est[1]))
        row["pair_param_err"] = errs_p
        row["param_err"] = max(errs_p.values()) if errs_p else float("nan")
    return row


def summarize(rows: list, title: str) -> None:
    """The metric table and the per-case table of `rows` (one case family)."""
    done = [r for r in rows if not r.get("skipped")]
    if not done:
        return
    singles = [r for r in done if r["kind"] == "single"]
    clean = [r for r in done if r["kind"] == "clean"]
    pairs = [r for r in done if r["kind"] == "pair"]
    ool = [r for r in done if r["kind"] == "ool"]
    top1 = np.mean([r["top1"] == r["truth"][0] for r in singles]) if singles else np.nan
    fp = np.mean([bool(r["accepted"]) for r in clean]) if clean else np.nan
    errs = [r["param_err"] for r in singles if "param_err" in r]
    perrs = [r["param_err"] for r in pairs if "param_err" in r]
    reds = [r["held_rms_reduction"] for r in singles + pairs]
    pair_rec = np.mean([len(set(r["accepted"]) & set(r["truth"])) / len(r["truth"]) for r in pairs]) if pairs else np.nan
    pair_prec = np.mean([len(set(r["accepted"]) & set(r["truth"])) / max(len(r["accepted"]), 1) for r in pairs]) if pairs else np.nan
    abst = np.mean([r["verdict"] == "unexplained" or not r["accepted"] and r["verdict"] != "nothing_missing" for r in ool]) if ool else np.nan
    ool_named = np.mean([bool(r["accepted"]) for r in ool]) if ool else np.nan
    rt = [r["runtime_s"] / r["rec_s"] * 60 for r in done]
    print(f"\n### {title}\n\n| metric | measured | target |\n|---|---|---|")
    print(f"| single-effect top-1 accuracy ({len(singles)} cases) | {100 * top1:.0f} % | >= 90 % |")
    wrong = np.mean([r["top1"] is not None and r["top1"] not in r["truth"] for r in singles]) if singles else np.nan
    amb_ok = sum(r["top1"] is None and any(r["truth"][0] in x for x in r.get("ambiguous", [])) for r in singles)
    unchecked = sum(r["top1"] is None and not r.get("ambiguous") and r["truth"][0] in r.get("unchecked", []) for r in singles)
    print(f"| single-effect confident wrong top-1 | {100 * wrong:.0f} % | 0 % |")
    print(f"| singles reported ambiguous with the truth among the alternatives | {amb_ok} | |")
    print(f"| singles not found, truth listed as not checkable from this data | {unchecked} | |")
    print(f"| false positives on clean ({len(clean)} cases) | {100 * fp:.0f} % | <= 5 % |")
    print(f"| median parameter error (top-1 correct, {len(errs)}) | {100 * np.median(errs) if errs else float('nan'):.0f} % (max {100 * max(errs) if errs else float('nan'):.0f} %) | <= 20 % |")
    print(f"| median held-out RMS residual reduction (singles + pairs) | {100 * np.median(reds) if reds else float('nan'):.0f} % | >= 50 % |")
    print(f"| pairs: recall / precision ({len(pairs)}) | {100 * pair_rec:.0f} % / {100 * pair_prec:.0f} % | |")
    print(f"| pairs: worst parameter error per case | {', '.join(f'{100 * x:.0f} %' for x in perrs) or '-'} | <= 20 % |")
    print(f"| out-of-library: verdict 'unexplained' ({len(ool)}) | {100 * abst:.0f} % (an effect named in {100 * ool_named:.0f} %) | abstain |")
    print(f"| runtime per 60 s of recording (median, max) | {np.median(rt):.0f} s, {max(rt):.0f} s | <= 60 s |")
    cpu = [r["cpu_s"] / r["rec_s"] * 60 for r in done if "cpu_s" in r]
    if cpu:   # process CPU time, all threads; on an idle 2-core machine the wall time is at least half of it
        print(f"| CPU time per 60 s of recording, all threads (median, max) | {np.median(cpu):.0f} s, {max(cpu):.0f} s | |")
    print(f"| cases skipped (budget) | {len(rows) - len(done)} | |")
    print("\n| case | truth | verdict | accepted | ambiguous | param est / true | held-out RMS red. | rec. s | s | CPU s |\n|---|---|---|---|---|---|---|---|---|---|")
    for r in done:
        pe = (" ".join(f"{x:.4g}" for x in r["param_est"]) + " / " + " ".join(f"{x:.4g}" for x in r["param_true"])
              if "param_est" in r else "")
        print(f"| {r['kind']} {r['scenario']} | {','.join(r['truth']) or 'clean'} {r.get('params', '')} | {r['verdict']} | "
              f"{','.join(r['accepted']) or '-'} | {'; '.join(' or '.join(x) for x in r.get('ambiguous', [])) or '-'} | {pe} | "
              f"{100 * r['held_rms_reduction']:.0f} % | {r['rec_s']:.1f} | {r['runtime_s']:.0f} | {r.get('cpu_s', float('nan')):.0f} |")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--budget-s", type=float, default=1150.0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--cases", nargs="+", default=None, metavar="PATTERN",
                    help="only cases whose id kind/scenario/effects/seed matches a shell pattern, e.g. "
                         "'single/contact/*' 'clean/*' '*/sensor_delay/*' (from the full, non-quick list)")
    ap.add_argument("--list", action="store_true", help="print the selected case ids and exit")
    ap.add_argument("--replay", default="auto", metavar="auto|whole|SECONDS",
                    help="the analysis's replay (as the CLI's --replay; default auto)")
    args = ap.parse_args()
    root = Path(args.out or tempfile.mkdtemp(prefix="mismatch_bench_"))
    (root / "recordings").mkdir(parents=True, exist_ok=True)
    (root / "labels").mkdir(exist_ok=True)
    rows, t_start = [], time.time()
    todo = select(cases(False), args.cases) if args.cases else cases(args.quick)
    if args.list:
        print("\n".join(case_id(*c) for c in todo))
        return 0
    for kind, scen, eff, seed in todo:
        if time.time() - t_start > args.budget_s:
            rows.append({"kind": kind, "scenario": scen, "truth": list(eff), "skipped": True})
            continue
        try:
            tr, ho, cfg, only = make_recordings(root, scen, eff, seed)
        except (RuntimeError, subprocess.TimeoutExpired) as e:   # a graph that would not record
            print(f"{case_id(kind, scen, eff, seed)}: not recorded: {e}", flush=True)
            rows.append({"kind": kind, "scenario": scen, "truth": list(eff), "skipped": True, "error": str(e)})
            continue
        t0, c0 = time.time(), time.process_time()
        a = analyze(cfg, [tr], [ho], progress=lambda s: None, only=only, replay=args.replay)
        rt = time.time() - t0
        row = score(kind, scen, eff, seed, a, rt, tr.duration + ho.duration)
        row["cpu_s"] = time.process_time() - c0   # all threads: on a loaded machine, wall time says little
        rows.append(row)
        truth, acc, raw_red = row["truth"], row["accepted"], row["held_rms_reduction"]
        amb = " ".join("(" + " or ".join(x) + ")" for x in row["ambiguous"])
        print(f"{kind:6s} {scen:7s} {','.join(truth) or 'clean':28s} -> {a.verdict:16s} {','.join(acc) or '-':30s} {amb} "
              f"err {row.get('param_err', float('nan')):.2f} red {raw_red:.2f} ({rt:.0f} s)", flush=True)
    (root / "results.json").write_text(json.dumps(rows, indent=1, default=float))
    gen = [r for r in rows if r["scenario"] != "graph"]
    graph = [r for r in rows if r["scenario"] == "graph"]
    summarize(gen, "Generated recordings")
    summarize(graph, "Graph recordings (sim_graph --fast --record, the policy acting, effect injected into sim_node)")
    print(f"\nresults: {root / 'results.json'}; total {time.time() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
