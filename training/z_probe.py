"""Which parts of the teacher's extrinsics a student recovers: drive a held-out env with the
student alone (as stage 2's evaluation does) and report, over samples past the first `skip` steps
of each episode,
- R^2 of z_hat against the teacher's z per latent dimension, and pooled (stage 2's eval/r2_z);
- for every group of the privileged vector (PRIV_LAYOUT: COM position, shape, mass, friction, ...)
  how much of it is linearly decodable from the teacher's z and from the student's z_hat (ridge
  regression fitted on half the envs, R^2 on the other half): what the teacher's latent carries
  about that quantity, and how much of it the student's estimate still carries.

    python -m training.z_probe --teacher T.pt --student S.pt [--envs 24] [--steps 300] [--skip 60] [--out DIR]

Prints a table and writes <out>/z_probe.json when --out is given.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from tactile_iht.envs.iht_env import PRIV_LAYOUT, IHTEnv
from tactile_iht.policy.checkpoint import load_checkpoint

from .stage2 import StudentConfig, _tensors, r2_score, student_env_config


def ridge_r2(x: np.ndarray, y: np.ndarray, train: np.ndarray, lam: float = 1e-3) -> float:
    """R^2 on the held-out rows (~train) of a ridge fit y ~ x (with intercept) on the train rows."""
    xm, ym = x[train].mean(0), y[train].mean(0)
    xs = x[train].std(0) + 1e-9
    a = (x[train] - xm) / xs
    w = np.linalg.solve(a.T @ a + lam * len(a) * np.eye(a.shape[1]), a.T @ (y[train] - ym))
    pred = ((x[~train] - xm) / xs) @ w + ym
    return r2_score(pred, y[~train])


@torch.no_grad()
def collect(teacher, student, env: IHTEnv, steps: int, skip: int, seed: int) -> dict[str, np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rows = {"z": [], "z_hat": [], "priv": [], "env": []}
    for _ in range(steps):
        o, p, ph, th = _tensors(obs)
        mu, _, z_hat = student(o, ph, th)
        keep = env.t >= skip
        rows["z"].append(teacher.encode(p).numpy()[keep])
        rows["z_hat"].append(z_hat.numpy()[keep])
        rows["priv"].append(obs["priv"][keep])
        rows["env"].append(np.flatnonzero(keep))
        obs, *_ = env.step(mu.clamp(-1, 1).numpy())
    return {k: np.concatenate(v) for k, v in rows.items()}


def probe(d: dict[str, np.ndarray]) -> dict:
    z, zh, priv = d["z"], d["z_hat"], d["priv"]
    train = d["env"] % 2 == 0                       # split by env: no episode on both sides
    out = {"samples": int(len(z)), "r2_pooled": r2_score(zh, z),
           "r2_per_dim": [r2_score(zh[:, [k]], z[:, [k]]) for k in range(z.shape[1])],
           "var_per_dim": z.var(0).tolist(), "groups": {}}
    i = 0
    for name, size in PRIV_LAYOUT:
        y = priv[:, i:i + size]
        i += size
        if float(y.var(0).sum()) < 1e-12:
            out["groups"][name] = {"constant": True}
            continue
        out["groups"][name] = {"from_z": ridge_r2(z, y, train), "from_z_hat": ridge_r2(zh, y, train)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--teacher", type=Path, required=True)
    ap.add_argument("--student", type=Path, required=True)
    ap.add_argument("--envs", type=int, default=24)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--skip", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1099)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    teacher = load_checkpoint(a.teacher, expect_kind="teacher").build()
    sck = load_checkpoint(a.student, expect_kind="student")
    student = sck.build()
    env = IHTEnv(student_env_config(StudentConfig().env, sck.spec.modality, sck.network.long_history,
                                    sck.network.long_stride, num_envs=a.envs, seed=a.seed))
    try:
        r = probe(collect(teacher, student, env, a.steps, a.skip, a.seed))
    finally:
        env.close()
    r.update(teacher=str(a.teacher), student=str(a.student), modality=sck.spec.modality, envs=a.envs, steps=a.steps)
    print(f"{a.student} ({sck.spec.modality}): pooled R^2(z_hat, z) {r['r2_pooled']:.3f} over {r['samples']} samples")
    print("per latent dimension (R^2 / variance): " + ", ".join(
        f"{q:.2f}/{v:.3f}" for q, v in zip(r["r2_per_dim"], r["var_per_dim"])))
    print(f"{'privileged group':<14} {'from z':>8} {'from z_hat':>11}")
    for name, g in r["groups"].items():
        print(f"{name:<14} " + ("constant" if g.get("constant") else f"{g['from_z']:8.3f} {g['from_z_hat']:11.3f}"))
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "z_probe.json").write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
