"""Stage 2: the tactile/proprio student (facts 2.2): transformer encoder -> z_hat, the teacher's
control policy frozen, loss MSE(z_hat, z) + MSE(a_hat, a), rollouts driven by the student.

    python -m training.stage2 --teacher training/runs/teacher/teacher.pt --modality s3_axis \
        --out training/runs/s3_axis --total-steps 300000 [--resume]

Writes <out>/student.pt, <out>/state.pt, <out>/scalars.csv, <out>/tb.
"""
from __future__ import annotations

import argparse
import copy
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tactile_iht.envs.config import EnvConfig, add_backend_args
from tactile_iht.envs.iht_env import IHTEnv
from tactile_iht.policy.checkpoint import load_checkpoint, save_checkpoint
from tactile_iht.policy.networks import Student
from tactile_iht.tactile.skin import check_modality

from .logger import EpisodeStats, ScalarLogger


@dataclass
class StudentConfig:
    """Stage-2 hyperparameters."""

    modality: str = "s3_axis"
    """Tactile modality (masking as the paper intends)."""
    total_steps: int = 300_000
    """Control steps (all envs)."""
    lr: float = 3e-4
    """Adam learning rate (the release's)."""
    iters_per_step: int = 2
    """Gradient steps per env step on the current batch (the release used 8 with 1000 envs)."""
    z_weight: float = 1.0
    """Weight of MSE(z_hat, z)."""
    action_weight: float = 1.0
    """Weight of MSE(a_hat, a)."""
    teacher_mix_steps: int = 0
    """Env steps at the start whose rollouts the teacher drives (0 = student-driven throughout)."""
    log_every: int = 50
    """Env steps between log rows."""
    save_every: int = 500
    """Env steps between checkpoints."""
    torch_threads: int = 1
    """torch threads."""
    seed: int = 0
    """Seed."""
    env: EnvConfig = field(default_factory=lambda: EnvConfig(num_envs=64, tactile=True))


def train(cfg: StudentConfig, teacher_path: Path, out: Path, resume: bool = False,
          max_minutes: float | None = None) -> Path:
    check_modality(cfg.modality)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    tck = load_checkpoint(teacher_path, expect_kind="teacher")
    teacher = tck.build()
    for p in teacher.parameters():
        p.requires_grad_(False)
    cfg.env.modality = cfg.modality
    cfg.env.tactile = True
    env = IHTEnv(cfg.env)
    student = Student(tck.network)
    student.control = copy.deepcopy(teacher.control)   # frozen control policy (and its obs normalizer)
    for p in student.control.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam(student.encoder.parameters(), lr=cfg.lr)
    steps, n_iter = 0, 0
    if resume and (out / "state.pt").exists():
        student.load_state_dict(load_checkpoint(out / "student.pt").state_dict)
        st = torch.load(out / "state.pt", weights_only=True)
        opt.load_state_dict(st["optimizer"])
        steps, n_iter = st["env_steps"], st["iteration"]
        print(f"resumed at {steps} steps")
    spec_d = env.spec.to_dict()
    spec_d.update(kind="student", modality=cfg.modality, initial_pose=env.cache.hand_q.reshape(-1, 16).mean(0).tolist())
    from tactile_iht.policy.spec import PolicySpec
    spec = PolicySpec.from_dict(spec_d)

    def save():
        save_checkpoint(out / "student.pt", student, spec,
                        training={"stage": 2, "config": asdict(cfg), "env_steps": steps, "teacher": str(teacher_path),
                                  "teacher_provenance": tck.provenance})
        torch.save({"optimizer": opt.state_dict(), "env_steps": steps, "iteration": n_iter}, out / "state.pt")

    log = ScalarLogger(out)
    stats = EpisodeStats()
    obs, _ = env.reset(seed=cfg.seed + n_iter)
    N = env.n
    t0 = time.time()
    bar = tqdm(total=cfg.total_steps, initial=steps, unit="step", dynamic_ncols=True, mininterval=5)
    acc = {"loss_z": [], "loss_a": [], "z_abs_err": []}
    step_t = time.time()
    while steps < cfg.total_steps:
        o = torch.from_numpy(obs["obs"])
        p = torch.from_numpy(obs["priv"])
        ph = torch.from_numpy(obs["proprio_hist"])
        th = torch.from_numpy(obs["tactile_hist"])
        with torch.no_grad():
            mu_t, _, z_t = teacher(o, p)
        student.encoder.proprio_norm.update(ph)
        for _ in range(cfg.iters_per_step):
            z_hat = student.encoder(ph, th)
            mu_s, _ = student.control(o, z_hat)
            lz = ((z_hat - z_t) ** 2).mean()
            la = ((mu_s - mu_t) ** 2).mean()
            loss = cfg.z_weight * lz + cfg.action_weight * la
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(student.encoder.parameters(), 1.0)
            opt.step()
        acc["loss_z"].append(float(lz.detach()))
        acc["loss_a"].append(float(la.detach()))
        acc["z_abs_err"].append(float((z_hat - z_t).abs().mean().detach()))
        drive = mu_t if n_iter < cfg.teacher_mix_steps else mu_s.detach()
        obs, r, term, trunc, info = env.step(drive.clamp(-1, 1).numpy())
        stats.add(info.get("episode"))
        steps += N
        n_iter += 1
        bar.update(N)
        if n_iter % cfg.log_every == 0:
            sc = {f"losses/{k}": float(np.mean(v)) for k, v in acc.items()}
            sc["charts/SPS"] = N * cfg.log_every / (time.time() - step_t)
            sc["charts/wall_min"] = (time.time() - t0) / 60
            sc.update(stats.summary())
            acc = {k: [] for k in acc}
            step_t = time.time()
            log.log(steps, sc)
            bar.set_postfix(lz=f"{sc['losses/loss_z']:.4f}", la=f"{sc['losses/loss_a']:.4f}",
                            disp=f"{sc.get('episode/disp', 0) * 100:.2f}cm")
        if n_iter % cfg.save_every == 0:
            save()
        if max_minutes is not None and (time.time() - t0) / 60 > max_minutes:
            break
    save()
    bar.close()
    log.close()
    env.close()
    return out / "student.pt"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="stage-2 tactile/proprio student")
    ap.add_argument("--teacher", type=Path, required=True)
    ap.add_argument("--modality", default="s3_axis")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--total-steps", type=int, default=StudentConfig.total_steps)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--max-minutes", type=float, default=None)
    ap.add_argument("--overlay", default=None, help="mismatch overlay YAML applied to every env (docs/mismatch.md)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    add_backend_args(ap)
    a = ap.parse_args(argv)
    cfg = StudentConfig(modality=a.modality, total_steps=a.total_steps, seed=a.seed,
                        env=EnvConfig(num_envs=a.num_envs, tactile=True, modality=a.modality, seed=a.seed + 17,
                                      stagger_start=True, overlay=a.overlay, backend=a.backend,
                                      warp_device=a.warp_device))
    print(train(cfg, a.teacher, a.out, resume=a.resume, max_minutes=a.max_minutes))


if __name__ == "__main__":
    main()
