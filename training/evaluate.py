"""Simulation evaluation: every policy in every condition, the paper's protocol beside a strict one,
with paired policy differences.

    python -m training.evaluate --policies teacher=.../teacher.pt s3_axis=... --episodes 100 --out DIR
    python -m training.evaluate --merge DIR1/rollouts.json DIR2/rollouts.json --out training/results/eval

Conditions (CONDITIONS): the training cylinder under the training randomization ("in_domain"), the
paper's test cylinder at 0/5/10/15/20 deg of tilt against the translation direction, the hammer,
screwdriver and bottle (the paper's out-of-distribution objects) at 0 deg and one tilt, each one
20 s episode per env with the training's goal distribution; and the "deploy" cells: the test
cylinder at 0 and 20 deg for 120 s (the paper's time limit) with the deployment's fixed goal
(PolicySpec.goal, a 4 cm displacement). Actions are the policy mean; "hold" keeps the grasp.

Per episode (the two protocols):
- paper: success = moved > 0 mm along the translation axis before any drop; distance = the maximum
  displacement before a drop (the paper's real-robot protocol, 5 rollouts of 120 s per cell);
- strict: success = moved > 0.5 cm and never dropped in the episode;
plus the drop rate, the goal reached (within the training's goal radius, 1 cm, at any time) and
the time to reach it.
Envs of one seed get the same objects, grasps and goals for every policy, so policy differences
are paired per env (difference of means with a 95 % normal interval of the paired differences).
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from tactile_iht import constants as C
from tactile_iht.envs.config import EnvConfig
from tactile_iht.envs.iht_env import IHTEnv
from tactile_iht.eval.metrics import translation_metrics_batch
from tactile_iht.eval.table import Z95, mean_std_ci, wilson_interval
from tactile_iht.policy.checkpoint import load_checkpoint
from tactile_iht.policy.spec import DEFAULT_GOAL

# (label, object, tilt, seconds, fixed goal displacement or None)
CONDITIONS = ([("in_domain", "cylinder_train", 0.0, 20, None)]
              + [("cylinder", "cylinder", t, 20, None) for t in (0.0, 5.0, 10.0, 15.0, 20.0)]
              + [(o, o, t, 20, None) for o, t in (("hammer", 0.0), ("hammer", 15.0), ("screwdriver", 0.0),
                                                   ("screwdriver", 10.0), ("bottle", 0.0), ("bottle", 5.0))]
              + [("cylinder_deploy_120s", "cylinder", t, 120, DEFAULT_GOAL[0]) for t in (0.0, 20.0)])
STRICT_THRESHOLD_M = 0.005
DROP_HEIGHT_M = 0.04


class Actor:
    """Batched deterministic policy from a checkpoint (or the hold baseline)."""

    def __init__(self, name: str, path: str | None):
        self.name = name
        self.ck = None if path in (None, "hold") else load_checkpoint(path)
        self.net = self.ck.build() if self.ck else None
        self.spec = self.ck.spec if self.ck else None
        self.modality = self.ck.spec.modality if self.ck and self.ck.kind == "student" else "s3_axis"
        self.needs_tactile = bool(self.ck and self.ck.kind == "student")

    def env_kwargs(self) -> dict:
        if self.spec is None or self.ck.kind != "student":
            return {}
        return {"long_history": self.spec.long_history, "long_stride": self.spec.long_stride}

    def __call__(self, obs: dict) -> np.ndarray:
        n = obs["obs"].shape[0]
        if self.net is None:
            return np.zeros((n, C.NUM_JOINTS))
        with torch.no_grad():
            if self.ck.kind == "teacher":
                mu, _, _ = self.net(torch.from_numpy(obs["obs"]), torch.from_numpy(obs["priv"]))
            else:
                mu, _, _ = self.net(torch.from_numpy(obs["obs"]), torch.from_numpy(obs["proprio_hist"]),
                                    torch.from_numpy(obs["tactile_hist"]))
        return mu.clamp(-1, 1).numpy()


def run_cell(actor: Actor, obj: str, tilt: float, episodes: int, seed: int, steps: int,
             goal_disp: float | None = None) -> list[dict]:
    """One episode per env; returns one dict per episode (module docstring)."""
    kw = {} if goal_disp is None else {"goal_range": (goal_disp, goal_disp), "goal_max_x": 0.2}
    env = IHTEnv(EnvConfig(num_envs=episodes, object=obj, tilt_deg=tilt, tactile=actor.needs_tactile,
                           modality=actor.modality, seed=seed, episode_steps=steps, **kw, **actor.env_kwargs()))
    obs, _ = env.reset(seed=seed)
    pos = np.zeros((episodes, steps + 1, 3))
    alive = np.ones((episodes, steps + 1), bool)
    pos[:, 0] = env.sim.obj_pos
    goal_world = env.sim.pad_pos + np.einsum("nij,nj->ni", env.sim.pad_rot, env.goal)
    goal_disp_ep = env.goal_disp.copy()
    done = np.zeros(episodes, bool)
    dropped = np.zeros(episodes, bool)
    for t in range(steps):
        obs, _, term, trunc, info = env.step(actor(obs))
        pos[:, t + 1] = info["obj_pos"]          # pre-reset pose, so a drop's last pose is kept
        alive[:, t + 1] = ~done                  # samples after an env's first episode are ignored
        dropped |= term & ~done
        done |= term | trunc
    env.close()
    tt = np.arange(steps + 1) * C.CONTROL_DT
    m = translation_metrics_batch(tt, pos, alive, success_threshold_m=0.0, goal=goal_world,
                                  goal_tolerance_m=float(np.sqrt(env.cfg.reward.goal_eps_sq)),
                                  drop_height_m=DROP_HEIGHT_M, time_limit_s=steps * C.CONTROL_DT)
    out = []
    for i in range(episodes):
        drop = bool(dropped[i] or m["dropped"][i])
        max_d = float(m["max_distance_m"][i])
        out.append({"env": i, "paper_success": bool(m["success"][i]), "strict_success": bool(max_d > STRICT_THRESHOLD_M
                                                                                             and not drop),
                    "max_distance_m": max_d, "dropped": drop, "drop_time_s": float(m["drop_time_s"][i]),
                    "goal_disp_m": float(goal_disp_ep[i]), "goal_reached": bool(m["goal_reached"][i]),
                    "time_to_goal_s": float(m["time_to_goal_s"][i]), "final_distance_m": float(m["final_distance_m"][i]),
                    "avg_velocity_m_s": float(m["avg_velocity_m_s"][i])})
    return out


def cell_key(r: dict) -> tuple:
    return (r["condition"], float(r["tilt_deg"]))


def summarize(rows: list[dict]) -> list[dict]:
    """One summary per (condition, tilt, policy)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(cell_key(r) + (r["policy"],), []).append(r)
    out = []
    for (cond, tilt, pol), rs in groups.items():
        n = len(rs)
        k_paper = sum(r["paper_success"] for r in rs)
        k_strict = sum(r["strict_success"] for r in rs)
        k_drop = sum(r["dropped"] for r in rs)
        k_goal = sum(r["goal_reached"] for r in rs)
        dist = [100 * r["max_distance_m"] for r in rs if r["paper_success"]]
        dm, ds, dci = mean_std_ci(dist)
        ttg = [r["time_to_goal_s"] for r in rs if r["goal_reached"]]
        out.append({"condition": cond, "tilt_deg": tilt, "policy": pol, "n": n,
                    "paper_success": k_paper / n, "paper_distance_cm": dm, "paper_distance_std_cm": ds,
                    "paper_distance_ci_cm": dci, "strict_success": k_strict / n,
                    "strict_ci": wilson_interval(k_strict, n), "drop_rate": k_drop / n,
                    "drop_ci": wilson_interval(k_drop, n), "goal_reached": k_goal / n,
                    "time_to_goal_s": float(np.median(ttg)) if ttg else math.nan,
                    "mean_max_distance_cm": float(np.mean([100 * r["max_distance_m"] for r in rs]))})
    return out


def paired_difference(a: list[dict], b: list[dict], field: str) -> tuple[float, tuple[float, float], int]:
    """Mean of a - b over envs present in both (paired by env index), with a 95 % normal interval."""
    bi = {r["env"]: float(r[field]) for r in b}
    d = np.array([float(r[field]) - bi[r["env"]] for r in a if r["env"] in bi])
    if d.size == 0:
        return math.nan, (math.nan, math.nan), 0
    m = float(d.mean())
    half = Z95 * float(d.std(ddof=1)) / math.sqrt(d.size) if d.size > 1 else 0.0
    return m, (m - half, m + half), int(d.size)


def comparisons(rows: list[dict], base: str = "s3_axis") -> list[dict]:
    """For every cell: base minus each other student (and the teacher), strict success and
    paper distance (cm; max before a drop, 0 for a rollout that did not move)."""
    cells: dict[tuple, dict[str, list[dict]]] = {}
    for r in rows:
        cells.setdefault(cell_key(r), {}).setdefault(r["policy"], []).append(r)
    out = []
    for (cond, tilt), by_pol in cells.items():
        if base not in by_pol:
            continue
        for other in by_pol:
            if other in (base, "hold"):
                continue
            s = paired_difference(by_pol[base], by_pol[other], "strict_success")
            dist_a = [{**r, "d": 100 * max(r["max_distance_m"], 0.0)} for r in by_pol[base]]
            dist_b = [{**r, "d": 100 * max(r["max_distance_m"], 0.0)} for r in by_pol[other]]
            d = paired_difference(dist_a, dist_b, "d")
            out.append({"condition": cond, "tilt_deg": tilt, "a": base, "b": other, "n": s[2],
                        "strict_success_diff": s[0], "strict_success_ci": s[1], "distance_diff_cm": d[0],
                        "distance_ci_cm": d[1]})
    return out


def _f(x: float, digits: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _pct(ci) -> str:
    return "–" if math.isnan(ci[0]) else f"[{100 * ci[0]:.0f}, {100 * ci[1]:.0f}]"


def markdown(summary: list[dict], comps: list[dict], header: str) -> str:
    lines = [header, "", "| condition | tilt | policy | n | paper success | paper distance (cm) | strict success "
             "[95 % CI] | drops [95 % CI] | goal reached | time to goal (s, median) |", "|---" * 10 + "|"]
    order = {c[0]: i for i, c in enumerate(CONDITIONS)}
    for s in sorted(summary, key=lambda s: (order.get(s["condition"], 99), s["tilt_deg"])):
        lines.append(f"| {s['condition']} | {s['tilt_deg']:g} | {s['policy']} | {s['n']} | "
                     f"{100 * s['paper_success']:.0f} % | {_f(s['paper_distance_cm'])} ± {_f(s['paper_distance_std_cm'])} | "
                     f"{100 * s['strict_success']:.0f} % {_pct(s['strict_ci'])} | {100 * s['drop_rate']:.0f} % "
                     f"{_pct(s['drop_ci'])} | {100 * s['goal_reached']:.0f} % | {_f(s['time_to_goal_s'], 1)} |")
    if comps:
        lines += ["", "Paired differences (same envs, objects, grasps and goals; 95 % normal intervals):", "",
                  "| condition | tilt | a − b | n | strict success diff (pp) | distance diff (cm) |", "|---" * 6 + "|"]
        for c in sorted(comps, key=lambda c: (order.get(c["condition"], 99), c["tilt_deg"], c["b"])):
            ci = c["strict_success_ci"]
            lines.append(f"| {c['condition']} | {c['tilt_deg']:g} | {c['a']} − {c['b']} | {c['n']} | "
                         f"{100 * c['strict_success_diff']:+.0f} [{100 * ci[0]:+.0f}, {100 * ci[1]:+.0f}] | "
                         f"{c['distance_diff_cm']:+.2f} [{c['distance_ci_cm'][0]:+.2f}, {c['distance_ci_cm'][1]:+.2f}] |")
    return "\n".join(lines) + "\n"


HEADER = ("Simulation evaluation (`training.evaluate`): one episode per env, mean actions, training "
          "randomization. Paper protocol: success = moved > 0 mm before any drop, distance = max before a drop "
          "(mean ± std over those successes). Strict: moved > 0.5 cm and never dropped. Drop: the object 4 cm below "
          "its start or off the pad. Goal reached: within 1 cm of the goal at any time. Intervals: Wilson (rates).")


def write(rows: list[dict], out: Path) -> list[dict]:
    out.mkdir(parents=True, exist_ok=True)
    summ = summarize(rows)
    comps = comparisons(rows)
    (out / "rollouts.json").write_text(_strict_json(rows))
    (out / "summary.json").write_text(_strict_json({"cells": summ, "comparisons": comps}))
    (out / "table.md").write_text(markdown(summ, comps, HEADER))
    return summ


def _strict_json(obj) -> str:
    """JSON with NaN written as null (strict readers refuse bare NaN)."""
    def clean(x):
        if isinstance(x, float):
            return None if math.isnan(x) or math.isinf(x) else x
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), allow_nan=False, indent=1)


def evaluate(policies: dict[str, str | None], episodes: int, out: Path, conditions=None, seed: int = 123,
             episodes_ood: int | None = None, episodes_deploy: int | None = None) -> list[dict]:
    rows: list[dict] = []
    for name, path in policies.items():
        actor = Actor(name, path)
        for label, obj, tilt, seconds, goal in (conditions or CONDITIONS):
            n = episodes
            if label in ("hammer", "screwdriver", "bottle") and episodes_ood:
                n = episodes_ood
            if goal is not None and episodes_deploy:
                n = episodes_deploy
            t0 = time.time()
            eps = run_cell(actor, obj, tilt, n, seed, int(round(seconds * C.POLICY_HZ)), goal)
            rows += [{"policy": name, "condition": label, "object": obj, "tilt_deg": tilt, **e} for e in eps]
            print(f"{name:14s} {label:20s} {tilt:4.0f} deg: paper {np.mean([e['paper_success'] for e in eps]):.2f} "
                  f"strict {np.mean([e['strict_success'] for e in eps]):.2f} drop {np.mean([e['dropped'] for e in eps]):.2f} "
                  f"max {100 * np.nanmean([e['max_distance_m'] for e in eps]):.2f} cm ({time.time() - t0:.0f} s)", flush=True)
            write(rows, out)
    return summarize(rows)


def merge(rollout_files: list[Path], out: Path) -> list[dict]:
    """One table from several evaluate runs' rollouts.json (e.g. one process per policy)."""
    rows = []
    for f in rollout_files:
        try:
            rows += json.loads(Path(f).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise SystemExit(f"evaluate --merge: cannot read {f}: {e}") from None
    return write(rows, out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="simulation evaluation table")
    ap.add_argument("--policies", nargs="+", default=[], help="name=path (path 'hold' = hold-still baseline)")
    ap.add_argument("--merge", nargs="+", type=Path, default=None, help="rollouts.json files to merge into one table")
    ap.add_argument("--episodes", type=int, default=100, help="episodes per cell (in-domain and test cylinder)")
    ap.add_argument("--episodes-ood", type=int, default=None, help="episodes per OOD-object cell (default --episodes)")
    ap.add_argument("--episodes-deploy", type=int, default=None, help="episodes per 120 s deploy cell (default --episodes)")
    ap.add_argument("--out", type=Path, default=Path("training/results/eval"))
    ap.add_argument("--seed", type=int, default=123, help="seed of the evaluation envs (use another for more episodes)")
    ap.add_argument("--conditions", default="all", help="'all' or comma-separated labels (in_domain,cylinder,...)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    if a.merge:
        merge(a.merge, a.out)
        return
    pol = {}
    for p in a.policies:
        name, sep, path = p.partition("=")
        if not sep or not name:
            ap.error(f"--policies takes name=path, got {p!r}")
        pol[name] = path
    labels = {c[0] for c in CONDITIONS}
    want = labels if a.conditions == "all" else set(a.conditions.split(","))
    if want - labels:
        ap.error(f"unknown condition(s) {sorted(want - labels)}; known: {sorted(labels)}")
    for n in (a.episodes, a.episodes_ood, a.episodes_deploy):
        if n is not None and n < 1:
            ap.error(f"episode counts must be >= 1, got {n}")
    conds = [c for c in CONDITIONS if c[0] in want]
    evaluate(pol, a.episodes, a.out, conds, seed=a.seed, episodes_ood=a.episodes_ood, episodes_deploy=a.episodes_deploy)


if __name__ == "__main__":
    main()
