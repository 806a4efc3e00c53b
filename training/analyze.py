"""The paper's two analyses (sec. VI-C) on simulated rollouts of the shipped students: z_hat
dispersion against success, and the finger gait's Poincare-section spread, tactile against
proprio-only (tactile_iht.analysis, the same code that analyses recorded bags).

    python -m training.analyze --policies s3_axis=.../s3_axis.pt proprio_only=.../proprio_only.pt \
        --episodes 8 --out training/results/analysis

Each (policy, condition) runs `episodes` envs for one 20 s episode with the training's goal
distribution (same seed, so the same objects, grasps and goals for every policy); joint angles and
velocities and z_hat are taken at every 20 Hz control step. Success is the strict one of
training.evaluate (moved > 0.5 cm, never dropped): the paper's "moved > 0 mm" is true for nearly
every simulated rollout and would leave nothing to correlate.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from tactile_iht import constants as C
from tactile_iht.analysis import AnalysisConfig, Rollout, analyse
from tactile_iht.envs.config import EnvConfig
from tactile_iht.envs.iht_env import IHTEnv

from .evaluate import STRICT_THRESHOLD_M, Actor

CONDITIONS = [("cylinder", 0.0), ("cylinder", 10.0), ("cylinder", 20.0), ("hammer", 0.0), ("screwdriver", 0.0),
              ("bottle", 0.0)]
LABELS = {"s3_axis": "S3-Axis", "u3_axis": "U3-Axis", "signed_shear": "Signed shear", "normal_only": "Normal only",
          "proprio_only": "Proprio-Only"}


def rollouts(actor: Actor, label: str, obj: str, tilt: float, episodes: int, seed: int, steps: int = 400) -> list[Rollout]:
    if actor.ck is None or actor.ck.kind != "student":
        raise SystemExit(f"analyze: {actor.name} is not a student checkpoint (z_hat is the student's estimate)")
    env = IHTEnv(EnvConfig(num_envs=episodes, object=obj, tilt_deg=tilt, tactile=True, modality=actor.modality,
                           seed=seed, episode_steps=steps, **actor.env_kwargs()))
    obs, _ = env.reset(seed=seed)
    q, qd, z = [env.sim.q.copy()], [env.sim.qd.copy()], []
    alive = np.ones(episodes, bool)
    n_alive = np.full(episodes, steps + 1)
    dropped = np.zeros(episodes, bool)
    max_disp = np.zeros(episodes)
    for t in range(steps):
        with torch.no_grad():
            mu, _, z_hat = actor.net(*(torch.from_numpy(obs[k]) for k in ("obs", "proprio_hist", "tactile_hist")))
        z.append(z_hat.numpy().astype(np.float64))
        obs, _, term, trunc, info = env.step(mu.clamp(-1, 1).numpy())
        q.append(env.sim.q.copy()); qd.append(env.sim.qd.copy())
        max_disp[alive] = np.maximum(max_disp[alive], info["disp"][alive])
        ended = (term | trunc) & alive
        n_alive[ended] = t + 2
        dropped |= term & alive
        alive &= ~(term | trunc)
    env.close()
    q, qd, z = np.stack(q, 1), np.stack(qd, 1), np.stack(z, 1)
    out = []
    for i in range(episodes):
        k = int(n_alive[i])
        tt = np.arange(k) * C.CONTROL_DT
        out.append(Rollout(name=f"{label}/{obj}/{tilt:g}/env{i}", policy=LABELS.get(label, label), object=obj,
                           tilt=tilt, t=tt, q=q[i, :k], qdot=qd[i, :k], z_hat=z[i, :k - 1], t_z=tt[:k - 1],
                           success=bool(not dropped[i] and max_disp[i] > STRICT_THRESHOLD_M),
                           distance=float(max_disp[i])))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="the paper's latent and gait analyses on simulated student rollouts")
    ap.add_argument("--policies", nargs="+", required=True, help="name=path of student checkpoints")
    ap.add_argument("--episodes", type=int, default=8, help="episodes per (policy, condition)")
    ap.add_argument("--seed", type=int, default=321)
    ap.add_argument("--out", type=Path, default=Path("training/results/analysis"))
    a = ap.parse_args(argv)
    if a.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {a.episodes}")
    torch.set_num_threads(1)
    rs: list[Rollout] = []
    for p in a.policies:
        name, sep, path = p.partition("=")
        if not sep:
            ap.error(f"--policies takes name=path, got {p!r}")
        actor = Actor(name, path)
        for obj, tilt in CONDITIONS:
            rs += rollouts(actor, name, obj, tilt, a.episodes, a.seed)
            print(f"{name} {obj} {tilt:g} deg: {a.episodes} rollouts", flush=True)
    cfg = AnalysisConfig(trim=False)
    analyse(rs, a.out, cfg)
    print(a.out)


if __name__ == "__main__":
    main()
