"""Closing the loop through the graph (issue 17 item 7): each bag's commands replayed through the
real simulated graph (`python -m iht_bringup.sim_graph --replay BAG --record`: sim_node driven by
replay_node instead of policy_node, from sim_node's start, with the recording's labels), once
without the overlay and once with the fitted `overlay.yaml`, and each replay's streams compared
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
from .model import Channel
from .recording import Recording
from .replay import STAMP_TOL

SECTION = "## Closing the loop through the graph"


def is_bag(path: str | Path) -> bool:
    p = Path(path)
    return p.is_dir() or p.suffix == ".mcap"


def replay_through_graph(bag: str | Path, out: str | Path, overlay: str | Path | None = None,
                         params: list[str] | None = None, timeout_s: float = 600.0) -> Path:
    """Run sim_graph --replay BAG --record [--overlay] into `out`; the replay's bag. RuntimeError
    with the graph's last lines when it fails."""
    cmd = [sys.executable, "-m", "iht_bringup.sim_graph", "--replay", str(bag), "--record", "--out", str(out)]
    if overlay:
        cmd += ["--overlay", str(overlay)]
    for p in params or []:
        cmd += ["--param", p]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or not (Path(out) / "bag").exists():
        tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-8:])
        raise RuntimeError(f"graph replay of {bag} failed (exit {r.returncode}):\n{tail}")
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


def check(bags: list[tuple[str, str]], recs: list[Recording], sigma: dict, overlay: str | Path, work: str | Path,
          params: list[str] | None = None, progress=print, alternatives: dict[str, str | Path] | None = None
          ) -> list[dict]:
    """bags: (role, path) of the recordings, recs their Recordings (same order). Each replayed through
    the graph without and with `overlay`, and with each of `alternatives` ({label: overlay path});
    one row per recording: {recording, role, before, after (normalised RMS per group), unmatched
    samples, replay bags, "alternatives": {label: the same for that overlay}}."""
    from .bagio import from_bag
    work = Path(work)
    runs = [("before", None), ("after", overlay)] + [(k, v) for k, v in (alternatives or {}).items()]
    rows = []
    for n, ((role, path), real) in enumerate(zip(bags, recs)):
        row = {"recording": str(path), "role": role, "alternatives": {}}
        ns0 = _first_js_ns(path)
        for k, (label, ov) in enumerate(runs):
            out = work / (f"{n}_{label}" if k < 2 else f"{n}_alt{k - 1}")
            progress(f"[mismatch] graph replay of {path} {'with ' + str(ov) if ov else 'without overlay'} -> {out}")
            bag = replay_through_graph(path, out, ov, params)
            rep = from_bag(bag)
            res, missing = residual(real, rep, (_first_js_ns(bag) - ns0) * 1e-9)
            got = {"resid": norm_rms(res, sigma), "bag": str(bag), "unmatched": missing}
            if k < 2:
                row[label], row[f"{label}_bag"], row[f"{label}_unmatched"] = got["resid"], got["bag"], missing
            else:
                row["alternatives"][label] = dict(got, overlay=str(ov))
        rows.append(row)
    return rows


def section(rows: list[dict]) -> list[str]:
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
    alts = list(dict.fromkeys(k for r in rows for k in r.get("alternatives", {})))
    if alts:
        L += ["", "What the data could not name (ambiguous), each alternative added to `overlay.yaml` and replayed "
              "through the graph: an alternative that does not bring the residual down is not what the recording "
              "holds; alternatives that do equally well are not told apart by this recording either.", "",
              "| recording | role | alternative | " + " | ".join(f"{g} after" for g in groups) + " |",
              "|---|---|---|" + "---|" * len(groups)]
        for r in rows:
            for k in alts:
                a = r["alternatives"].get(k)
                if a:
                    L.append(f"| {r['recording']} | {r['role']} | {k} | " +
                             " | ".join(f"{a['resid'].get(g, float('nan')):.2f}" for g in groups) + " |")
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


def append_to_report(out: str | Path, rows: list[dict]) -> None:
    """The section as report.md's last, and "graph_replay" in mismatch.json."""
    out = Path(out)
    md = out / "report.md"
    md.write_text(md.read_text().rstrip("\n") + "\n\n" + "\n".join(section(rows)) + "\n")
    js = json.loads((out / "mismatch.json").read_text())
    js["graph_replay"] = rows
    js["graph_preferred_alternative"] = preferred_alternative(rows)
    (out / "mismatch.json").write_text(json.dumps(js, indent=1, default=float))
