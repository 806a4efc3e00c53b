"""Closing the loop through the graph (issue 17 item 7): each bag's commands replayed through the
real simulated graph (`python -m iht_bringup.sim_graph --replay BAG --record`: sim_node driven by
replay_node instead of policy_node, from sim_node's start, with the recording's labels), once
without the overlay, once with the fitted `overlay.yaml` and, where it carries two or more
effects, without each of them in turn (backward elimination: which effects the graph confirms), and each
replay's streams compared
with the recording: the tool's residual (model.Channel.residual, real - replayed, at the
recording's stamps) normalised by the tool's noise floors (fit.Problem.sigma of the training
recordings), RMS per group, as in the report's residual table (1 = noise).

The graph is run as a subprocess; this module imports nothing from ROS."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .. import constants as C
from .model import Channel, State
from .overlay import overlay_from_state
from .recording import Recording
from .replay import STAMP_TOL

SECTION = "## Closing the loop through the graph"


def is_bag(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() or p.suffix == ".mcap"


class GraphReplayError(RuntimeError):
    """A graph replay that failed: the command, its exit code and the graph's last lines."""


def replay_through_graph(bag: str | Path, out: str | Path, overlay: str | Path | None = None,
                         params: list[str] | None = None, timeout_s: float = 600.0) -> Path:
    """Run sim_graph --replay BAG --record [--overlay] into `out`; the replay's bag. GraphReplayError
    with the graph's last lines when it fails."""
    cmd = [sys.executable, "-m", "iht_bringup.sim_graph", "--replay", str(bag), "--record", "--out", str(out)]
    if overlay:
        cmd += ["--overlay", str(overlay)]
    for p in params or []:
        cmd += ["--param", p]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or not (Path(out) / "bag").exists():
        tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-8:])
        raise GraphReplayError(f"graph replay of {bag} failed (exit {r.returncode}):\n{tail}")
    return Path(out) / "bag"


def _first_js_ns(path: str | Path) -> int:
    from ..io import read_bag
    return int(read_bag(path, topics=[C.TOPIC_JOINT_STATES]).joints(C.TOPIC_JOINT_STATES).stamp_ns[0])


def _match(t_real: np.ndarray, t_rep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices (real, replayed) of samples with the same stamp (within STAMP_TOL)."""
    k = np.clip(np.searchsorted(t_rep, t_real - STAMP_TOL), 0, len(t_rep) - 1)
    ok = np.abs(t_rep[k] - t_real) <= STAMP_TOL
    return np.flatnonzero(ok), k[ok]


def residual(real: Recording, rep: Recording, shift_s: float = 0.0) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """The tool's residual real - replayed per group ("q", "obj", "tac") on the samples both have
    (replayed stamps - shift_s = recorded stamps), and how many recorded samples had no partner."""
    def sub(t_real, t_rep):
        return _match(np.asarray(t_real), np.asarray(t_rep) - shift_s)

    i, j = sub(real.t_js, rep.t_js)
    r = Recording(name=real.name, t_cmd=real.t_cmd, q_cmd=real.q_cmd, t_js=real.t_js[i], q=real.q[i],
                  qd=real.qd[i], effort=real.effort[i], meta=real.meta)
    pred = {"q": rep.q[j]}
    missing = {"q": len(real.t_js) - len(i)}
    if real.has_object and rep.has_object:
        i2, j2 = sub(real.t_pose, rep.t_pose)
        r.t_pose, r.obj_pos, r.obj_quat = real.t_pose[i2], real.obj_pos[i2], real.obj_quat[i2]
        pred["obj_pos"], pred["obj_quat"] = rep.obj_pos[j2], rep.obj_quat[j2]
        missing["obj"] = len(real.t_pose) - len(i2)
    if real.has_tactile and rep.has_tactile:
        i3, j3 = sub(real.t_tac, rep.t_tac)
        r.t_tac, r.field = real.t_tac[i3], real.field[i3]
        f = rep.field[j3]
        pred["tac"] = f.reshape(len(f), -1)
        missing["tac"] = len(real.t_tac) - len(i3)
    return Channel.residual(SimpleNamespace(rec=r), pred), missing


def norm_rms(res: dict[str, np.ndarray], sigma: dict[str, np.ndarray]) -> dict[str, float]:
    """RMS of residual / noise floor per group (1 = noise), the report's measure."""
    return {g: float(np.sqrt(np.mean((res[g] / sigma[g]) ** 2))) for g in res if g in sigma and res[g].size}


# An ambiguous pair whose alternatives are each one simulator parameter: the graph replays each.
ALTERNATIVE_OVERLAY = {"actuation_delay": ("engine", "command_delay_s", "d"),
                       "sensor_delay": ("sensor", "joint_state_delay_s", "d")}


def alternative_overlays(overlay: dict, ambiguous: list[dict]) -> dict[str, dict]:
    """For each ambiguous effect the data could not name (mismatch.json "ambiguous": alternatives
    with their estimates), the fitted overlay plus that alternative at its estimate: {label:
    overlay}. Only alternatives that are one simulator parameter (ALTERNATIVE_OVERLAY)."""
    out = {}
    for amb in ambiguous:
        for alt in amb.get("alternatives") or []:
            if alt not in ALTERNATIVE_OVERLAY or alt not in (amb.get("estimates") or {}):
                continue
            sec, key, par = ALTERNATIVE_OVERLAY[alt]
            v = float(amb["estimates"][alt][par])
            ov = json.loads(json.dumps(overlay))
            ov.setdefault(sec, {})[key] = v
            out[f"{alt} {v * 1e3:.1f} ms" if par == "d" else f"{alt} {v:.4g}"] = ov
    return out


def effect_keys(name: str) -> list[tuple[str, str]]:
    """The (section, key) entries of an overlay that effect `name` writes (mismatch.overlay's own
    mapping, read off its output for that effect alone); [] for an effect the overlay does not carry
    (encoder_offset: the robot's calibration error)."""
    st = State()
    # two no-effect values the overlay cannot write: pad friction "the scene's own" (None), no saturation (1/0)
    st.engine.pad_friction, st.sensor.inv_saturation = 1.0, 1.0
    ov = overlay_from_state(st, [name])
    return [(sec, k) for sec in ("engine", "object", "sensor") for k in ov[sec]]


def carried(overlay: dict, accepted: list[str]) -> list[str]:
    """The accepted effects that `overlay` carries (in order, once each)."""
    return [e for e in dict.fromkeys(accepted) if any(k in overlay.get(sec, {}) for sec, k in effect_keys(e))]


def drop_effects(overlay: dict, names) -> dict:
    """A copy of `overlay` without the entries of the effects `names`."""
    ov = json.loads(json.dumps(overlay))
    for e in names:
        for sec, k in effect_keys(e):
            ov.get(sec, {}).pop(k, None)
    return ov


# An effect the graph confirms: leaving it out raises the held-out graph replay's worst group by
# more than this factor (deterministic replays: any rise is real; a stand-in that fits the tool's
# own model-form error costs nothing or helps when left out).
CONFIRM_RATIO = 1.05


def worst(rows: list[dict], resid: list[dict]) -> float:
    """max over the held-out recordings (every one if none is held out) and groups of `resid`
    (normalised RMS per group, one dict per row)."""
    held = [x for r, x in zip(rows, resid) if r["role"] != "train"] or resid
    return max(max(x.values()) for x in held)


def eliminate(rows: list[dict], overlay: dict, accepted: list[str], run) -> dict:
    """Backward elimination on the graph: while the overlay carries two or more effects, replay it
    without each of them in turn (`run(overlay, label)` -> one residual dict per row) and drop the
    one whose absence lowers the held-out worst group most, if leaving it out costs at most
    CONFIRM_RATIO; stop when every effect left is needed. Each row gets "without" ({label: resid},
    label "a+b" for the effects left out) and, when some effect was dropped, "confirmed" (the
    residual with the rest). {"effects": {name: {"confirmed", "worst_with", "worst_without"}},
    "dropped": [in order], "steps": [...], "overlay": the overlay of the confirmed effects (None if
    nothing was dropped)}."""
    keep, dropped, steps, effects = carried(overlay, accepted), [], [], {}
    cur = [r["after"] for r in rows]
    for r in rows:
        r.setdefault("without", {})
    while len(keep) >= 2:
        w, tried = worst(rows, cur), {}
        for e in keep:
            label = "+".join(dropped + [e])
            res = run(drop_effects(overlay, dropped + [e]), label)
            for r, x in zip(rows, res):
                r["without"][label] = {"resid": x}
            tried[e] = (worst(rows, res), res)
        e = min(tried, key=lambda k: tried[k][0])
        steps.append({"with": list(keep), "worst_with": w, "worst_without": {k: v[0] for k, v in tried.items()}})
        for k, (wo, _) in tried.items():
            effects[k] = {"confirmed": bool(wo > CONFIRM_RATIO * w), "worst_with": w, "worst_without": wo}
        if tried[e][0] > CONFIRM_RATIO * w:
            break            # every effect left is needed
        dropped.append(e)
        keep.remove(e)
        cur = tried[e][1]
    if not dropped:
        return {"effects": effects, "dropped": [], "steps": steps, "overlay": None}
    if len(keep) == 1:   # the one left: without it is the plain simulator (the rows' "before")
        w, wo = worst(rows, cur), worst(rows, [r["before"] for r in rows])
        effects[keep[0]] = {"confirmed": bool(wo > CONFIRM_RATIO * w), "worst_with": w, "worst_without": wo}
    for r, x in zip(rows, cur):
        r["confirmed"] = x
    return {"effects": effects, "dropped": dropped, "steps": steps, "overlay": drop_effects(overlay, dropped)}


def check(bags: list[tuple[str, str]], recs: list[Recording], sigma: dict, overlay: str | Path, work: str | Path,
          params: list[str] | None = None, progress=print, alternatives: dict[str, str | Path] | None = None
          ) -> list[dict]:
    """bags: (role, path) of the recordings, recs their Recordings (same order). Each replayed through
    the graph without and with `overlay`, and with each of `alternatives` ({label: overlay path});
    one row per recording: {recording, role, before, after (normalised RMS per group), unmatched
    samples, replay bags, "alternatives": {label: the same for that overlay}}."""
    work = Path(work)
    runs = [("before", None, None), ("after", overlay, None)] + \
        [(k, v, "alternatives") for k, v in (alternatives or {}).items()]
    rows = []
    for n, ((role, path), real) in enumerate(zip(bags, recs)):
        row = {"recording": str(path), "role": role, "alternatives": {}}
        ns0 = _first_js_ns(path)
        for k, (label, ov, kind) in enumerate(runs):
            out = work / (f"{n}_{label}" if kind is None else f"{n}_alt{k - 1}")
            got = replay_one(path, ns0, real, sigma, ov, out, params, progress)
            if kind is None:
                row[label], row[f"{label}_bag"], row[f"{label}_unmatched"] = got["resid"], got["bag"], got["unmatched"]
            else:
                row[kind][label] = dict(got, overlay=str(ov))
        rows.append(row)
    return rows


def replay_one(path, ns0: int, real: Recording, sigma: dict, ov, out: Path, params, progress) -> dict:
    """One graph replay of bag `path` (its first joint-state stamp ns0) with overlay `ov` (None: the
    plain simulator) into `out`: {"resid": normalised RMS per group, "bag", "unmatched"}."""
    from .bagio import from_bag
    progress(f"[mismatch] graph replay of {path} {'with ' + str(ov) if ov else 'without overlay'} -> {out}")
    bag = replay_through_graph(path, out, ov, params)
    res, missing = residual(real, from_bag(bag), (_first_js_ns(bag) - ns0) * 1e-9)
    return {"resid": norm_rms(res, sigma), "bag": str(bag), "unmatched": missing}


def graph_runner(bags: list[tuple[str, str]], recs: list[Recording], sigma: dict, out: str | Path,
                 params: list[str] | None = None, progress=print):
    """`run(overlay, label)` for eliminate: writes the overlay to out/overlay_without_{label}.yaml and
    replays every bag with it (out/graph_replay/{n}_without_{label}); one residual dict per bag."""
    import yaml
    out = Path(out)

    def run(ov: dict, label: str) -> list[dict]:
        path = out / f"overlay_without_{label}.yaml"
        path.write_text(yaml.safe_dump(ov, sort_keys=False))
        return [replay_one(p, _first_js_ns(p), real, sigma, path, out / "graph_replay" / f"{n}_without_{label}",
                           params, progress)["resid"] for n, ((_, p), real) in enumerate(zip(bags, recs))]
    return run


def _runs_table(rows: list[dict], kind: str, column: str, labels: list[str], groups: list[str]) -> list[str]:
    """A markdown table of the extra replays row[kind][label]["resid"], one line per recording and label."""
    L = [f"| recording | role | {column} | " + " | ".join(f"{g} after" for g in groups) + " |",
         "|---|---|---|" + "---|" * len(groups)]
    for r in rows:
        for k in labels:
            a = r.get(kind, {}).get(k)
            if a:
                L.append(f"| {r['recording']} | {r['role']} | {k} | " +
                         " | ".join(f"{a['resid'].get(g, float('nan')):.2f}" for g in groups) + " |")
    return L


def section(rows: list[dict], confirmed: dict | None = None) -> list[str]:
    groups = [g for g in ("q", "obj", "tac") if any(g in r["before"] for r in rows)]
    L = [SECTION, "",
         "Each recording's commands replayed through the simulated graph (`sim_graph --replay BAG --record`: "
         "sim_node driven by replay_node from its start), without (before) and with (after) `overlay.yaml`; "
         "residual recording - replay, RMS in units of the noise floor (1 = noise).", "",
         "| recording | role | " + " | ".join(f"{g} before | {g} after" for g in groups) + " |",
         "|---|---|" + "---|---|" * len(groups)]
    for r in rows:
        cells = []
        for g in groups:
            cells += [f"{r['before'].get(g, float('nan')):.2f}", f"{r['after'].get(g, float('nan')):.2f}"]
        L.append(f"| {r['recording']} | {r['role']} | " + " | ".join(cells) + " |")
    wo = list(dict.fromkeys(k for r in rows for k in r.get("without", {})))
    if wo and confirmed:
        L += ["", "Effects left out of `overlay.yaml` in turn, replayed through the graph (backward elimination: the "
              "effect whose absence lowers the held-out recordings' worst group most is dropped while leaving it out "
              f"costs at most {100 * (CONFIRM_RATIO - 1):.0f} %; an effect is confirmed when leaving it out costs more).", "",
              *_runs_table(rows, "without", "left out", wo, groups), ""]
        for k, c in confirmed["effects"].items():
            L.append(f"- **{k}**: " + ("confirmed" if c["confirmed"] else "not confirmed on the graph") +
                     f" (held-out worst group {c['worst_without']:.2f}x without it, {c['worst_with']:.2f}x with it)")
        drop = confirmed["dropped"]
        if drop:
            L += ["", f"The graph reproduces the recordings at least as well without {', '.join(drop)}: what the tool fitted "
                  "there stands in for its own model form of the other effects, and the simulator does not need it. "
                  "Use `overlay_confirmed.yaml` (the fitted overlay without it); its residual:", "",
                  "| recording | role | " + " | ".join(f"{g} confirmed" for g in groups) + " |",
                  "|---|---|" + "---|" * len(groups)]
            for r in rows:
                if "confirmed" in r:
                    L.append(f"| {r['recording']} | {r['role']} | " +
                             " | ".join(f"{r['confirmed'].get(g, float('nan')):.2f}" for g in groups) + " |")
    alts = list(dict.fromkeys(k for r in rows for k in r.get("alternatives", {})))
    if alts:
        L += ["", "What the data could not name (ambiguous), each alternative added to `overlay.yaml` and replayed "
              "through the graph: an alternative that does not bring the residual down is not what the recording "
              "holds; alternatives that do equally well are not told apart by this recording either.", "",
              *_runs_table(rows, "alternatives", "alternative", alts, groups)]
        best = preferred_alternative(rows)
        L += ["", f"On the held-out recordings the graph replay prefers **{best}** (its worst group at most half "
                  "every other alternative's)." if best else
                  "On the held-out recordings no alternative does twice as well as the others: the graph does not "
                  "tell them apart either."]
    return L


def preferred_alternative(rows: list[dict]) -> str | None:
    """The ambiguous alternative whose graph replay reproduces the held-out recordings best by a
    factor of two: its worst group (max over q, obj, tac of the normalised RMS, the worst recording)
    at most half every other alternative's. None if there is no such one (or no alternatives)."""
    held = [r for r in rows if r["role"] != "train"] or rows
    labels = list(dict.fromkeys(k for r in held for k in r.get("alternatives", {})))
    worst = {k: max(max(r["alternatives"][k]["resid"].values()) for r in held if k in r["alternatives"]) for k in labels}
    if len(worst) < 2:
        return None
    k = min(worst, key=worst.get)
    return k if all(worst[k] <= 0.5 * v for j, v in worst.items() if j != k) else None


def append_to_report(out: str | Path, rows: list[dict], confirmed: dict | None = None) -> None:
    """The section as report.md's last, and "graph_replay" (with "graph_confirmation", confirm's
    result) in mismatch.json."""
    out = Path(out)
    md = out / "report.md"
    md.write_text(md.read_text().rstrip("\n") + "\n\n" + "\n".join(section(rows, confirmed)) + "\n")
    js = json.loads((out / "mismatch.json").read_text())
    js["graph_replay"] = rows
    js["graph_preferred_alternative"] = preferred_alternative(rows)
    js["graph_confirmation"] = confirmed or {"effects": {}, "dropped": [], "steps": [], "overlay": None}
    (out / "mismatch.json").write_text(json.dumps(js, indent=1, default=float))
