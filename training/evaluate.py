"""Simulation evaluation: the paper's metrics for every policy and condition, with a hold-still
baseline, as a Markdown/CSV table (metrics and aggregation from tactile_iht.eval).

    python -m training.evaluate --policies teacher=training/runs/teacher/teacher.pt s3_axis=... \
        --episodes 50 --out training/results/eval

Conditions: the training cylinder under the full training randomization ("in-domain", 0 deg), the
paper's test cylinder at 0/5/10/15/20 deg of tilt against the translation direction, and the
hammer, screwdriver and bottle at 0 deg and one tilt each. Each cell runs `episodes` parallel
envs for one 20 s episode (the paper's real-robot time limit is 120 s). Actions are the policy
mean. "hold" keeps the grasp's targets (zero action).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from tactile_iht import constants as C
from tactile_iht.envs.config import EnvConfig
from tactile_iht.envs.iht_env import IHTEnv
from tactile_iht.eval.metrics import translation_metrics_batch
from tactile_iht.eval.table import Rollout, aggregate, markdown_table, write_rows_csv
from tactile_iht.eval.metrics import RolloutMetrics
from tactile_iht.policy.checkpoint import load_checkpoint

# (label, object, tilt)
CONDITIONS = [("in_domain", "cylinder_train", 0.0)] + [("cylinder", "cylinder", t) for t in (0.0, 5.0, 10.0, 15.0, 20.0)] + [
    ("hammer", "hammer", 0.0), ("hammer", "hammer", 15.0), ("screwdriver", "screwdriver", 0.0),
    ("screwdriver", "screwdriver", 10.0), ("bottle", "bottle", 0.0), ("bottle", "bottle", 5.0)]
SUCCESS_THRESHOLD_M = 0.005


class Actor:
    """Batched deterministic policy from a checkpoint (or the hold baseline)."""

    def __init__(self, name: str, path: str | None):
        self.name = name
        self.ck = None if path in (None, "hold") else load_checkpoint(path)
        self.net = self.ck.build() if self.ck else None
        self.modality = self.ck.spec.modality if self.ck and self.ck.kind == "student" else "s3_axis"
        self.needs_tactile = bool(self.ck and self.ck.kind == "student")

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


def run_cell(actor: Actor, obj: str, tilt: float, episodes: int, seed: int, steps: int = 400) -> list[RolloutMetrics]:
    env = IHTEnv(EnvConfig(num_envs=episodes, object=obj, tilt_deg=tilt, tactile=actor.needs_tactile,
                           modality=actor.modality, seed=seed, episode_steps=steps))
    obs, _ = env.reset(seed=seed)
    pos = np.zeros((episodes, steps + 1, 3))
    alive = np.ones((episodes, steps + 1), bool)
    pos[:, 0] = env.sim.obj_pos
    goal_world = env.sim.pad_pos + np.einsum("nij,nj->ni", env.sim.pad_rot, env.goal)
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
    m = translation_metrics_batch(tt, pos, alive, success_threshold_m=SUCCESS_THRESHOLD_M, goal=goal_world,
                                  drop_height_m=0.04)
    out = []
    for i in range(episodes):
        gr = m["goal_reached"][i]
        out.append(RolloutMetrics(
            success=bool(m["success"][i]) and not bool(dropped[i]), max_distance_m=float(m["max_distance_m"][i]),
            avg_velocity_m_s=float(m["avg_velocity_m_s"][i]), mean_velocity_m_s=float(m["mean_velocity_m_s"][i]),
            final_distance_m=float(m["final_distance_m"][i]), time_to_max_s=float(m["time_to_max_s"][i]),
            duration_s=float(m["duration_s"][i]), dropped=bool(dropped[i] or m["dropped"][i]), drop_time_s=float(m["drop_time_s"][i]),
            goal_reached=None if gr is None else bool(gr), min_goal_distance_m=float(m["min_goal_distance_m"][i]),
            time_to_goal_s=float(m["time_to_goal_s"][i]), samples=int(m["samples"][i])))
    return out


def evaluate(policies: dict[str, str | None], episodes: int, out: Path, conditions=None, seed: int = 123,
             steps: int = 400) -> list:
    out.mkdir(parents=True, exist_ok=True)
    rollouts: list[Rollout] = []
    raw = []
    for name, path in policies.items():
        actor = Actor(name, path)
        for label, obj, tilt in (conditions or CONDITIONS):
            t0 = time.time()
            ms = run_cell(actor, obj, tilt, episodes, seed, steps)
            for i, m in enumerate(ms):
                rollouts.append(Rollout(policy=name, object=label, tilt_deg=tilt, metrics=m, source=f"env{i}"))
                raw.append({"policy": name, "object": label, "tilt_deg": tilt, **m.as_dict()})
            dr = np.mean([m.dropped for m in ms])
            print(f"{name:14s} {label:12s} {tilt:4.0f} deg: success {np.mean([m.success for m in ms]):.2f} "
                  f"drop {dr:.2f} max {100 * np.nanmean([m.max_distance_m for m in ms]):.2f} cm "
                  f"({time.time() - t0:.0f} s)", flush=True)
            rows = aggregate(rollouts)
            (out / "table.md").write_text(header(episodes, steps) + markdown_table(rows))
            write_rows_csv(rows, out / "table.csv")
            (out / "rollouts.json").write_text(json.dumps(raw, default=float))
    return aggregate(rollouts)


def merge(rollout_files: list[Path], out: Path, episodes: int, steps: int = 400) -> list:
    """One table from several evaluate runs' rollouts.json (e.g. one process per policy)."""
    fields = set(RolloutMetrics.__dataclass_fields__)
    rollouts = []
    for f in rollout_files:
        for i, r in enumerate(json.loads(Path(f).read_text())):
            m = RolloutMetrics(**{k: v for k, v in r.items() if k in fields})
            rollouts.append(Rollout(policy=r["policy"], object=r["object"], tilt_deg=r["tilt_deg"], metrics=m,
                                    source=f"{f}:{i}"))
    rows = aggregate(rollouts)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(header(episodes, steps) + markdown_table(rows))
    write_rows_csv(rows, out / "table.csv")
    return rows


def header(episodes: int, steps: int) -> str:
    return (f"Simulation evaluation: {episodes} episodes per cell (one {steps * C.CONTROL_DT:.0f} s episode per env), "
            f"full training randomization, mean actions. Success = max displacement along the translation axis > "
            f"{SUCCESS_THRESHOLD_M * 100:.1f} cm without a drop (the paper: > 0 mm in 120 s; 0.5 cm here so that sub-mm "
            "jitter of a held object does not count). Dist./Vel. over successful rollouts (mean ± std, 95 % t "
            "interval); success with a 95 % Wilson interval; goal reached = within 2.24 cm of the goal at any time.\n\n")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="simulation evaluation table")
    ap.add_argument("--policies", nargs="+", default=[], help="name=path (path 'hold' = hold-still baseline)")
    ap.add_argument("--merge", nargs="+", type=Path, default=None, help="rollouts.json files to merge into one table")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--out", type=Path, default=Path("training/results/eval"))
    ap.add_argument("--seed", type=int, default=123, help="seed of the evaluation envs (use another for more episodes)")
    ap.add_argument("--conditions", default="all", help="'all' or comma-separated labels (in_domain,cylinder,...)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    if a.merge:
        merge(a.merge, a.out, a.episodes, a.steps)
        return
    pol = dict(p.split("=", 1) for p in a.policies)
    conds = CONDITIONS if a.conditions == "all" else [c for c in CONDITIONS if c[0] in a.conditions.split(",")]
    evaluate(pol, a.episodes, a.out, conds, seed=a.seed, steps=a.steps)


if __name__ == "__main__":
    main()
