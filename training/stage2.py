"""Stage 2: the tactile/proprio student (facts 2.2): transformer encoder -> z_hat, the teacher's
control policy frozen, loss MSE(z_hat, z) + MSE(a_hat, a).

    python -m training.stage2 --teacher training/runs/teacher/teacher.pt --modality s3_axis \
        --out training/runs/s3_axis --total-steps 600000 [--resume]

The loop is rollout-then-fit over an aggregated buffer (DAgger; `../shared/facts/student_training.md`
section 5), not the release's "a few Adam steps on the batch just stepped":
1. Collect `horizon` steps from every env. Each env's episode is driven by the teacher with
   probability beta (1 -> 0 linearly over `mix_steps`, drawn per episode) and by the student
   otherwise; every visited state is labelled with the teacher's z and action.
2. Append the samples to a FIFO buffer of the last `buffer_size` samples (histories stored
   compactly: proprio float16, tactile int8).
3. Take `updates_per_rollout` Adam steps on minibatches drawn uniformly from the whole buffer, so a
   batch spans many episodes, objects and phases.
Every `eval_every` env steps a separate evaluation env (other seed, its own objects) is driven by
the student alone for `eval_steps`, and the held-out R^2 of z_hat against the teacher's z (after
the first `eval_skip` steps of each episode) is logged as eval/r2_z with the episode statistics.

Writes <out>/student.pt, <out>/state.pt (optimizer and counters; the buffer is refilled on
--resume), <out>/scalars.csv, <out>/tb.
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
from tactile_iht.policy.networks import NetworkConfig, Student
from tactile_iht.policy.spec import PolicySpec
from tactile_iht.tactile.skin import check_modality

from .logger import EpisodeStats, ScalarLogger


@dataclass
class StudentConfig:
    """Stage-2 hyperparameters."""

    modality: str = "s3_axis"
    """Tactile modality (masking as the paper intends)."""
    total_steps: int = 600_000
    """Control steps (all envs, training env only)."""
    lr: float = 3e-4
    """Adam learning rate (the release's)."""
    horizon: int = 32
    """Steps per env per rollout."""
    buffer_size: int = 120_000
    """FIFO buffer of labelled samples (~45 rollouts of 64 envs x 32 steps: RMA's 120 k per update)."""
    updates_per_rollout: int = 16
    """Adam steps per rollout, on minibatches drawn from the whole buffer."""
    minibatch: int = 512
    """Samples per Adam step."""
    z_weight: float = 1.0
    """Weight of MSE(z_hat, z)."""
    action_weight: float = 1.0
    """Weight of MSE(a_hat, a) through the frozen control policy."""
    mix_steps: int = 100_000
    """Env steps over which the teacher-driven share of episodes falls from 1 to 0 (DAgger's beta)."""
    history: int = 30
    """Recent steps in the student's context (the release's 1.5 s)."""
    long_history: int = 30
    """Long-context rows before them (0 = the release's context only)."""
    long_stride: int = 10
    """Steps between long-context rows (30 x 10 = 15 s)."""
    ff_dim: int = 128
    """Transformer feed-forward width of the encoder (measured: an update at batch 512 with the long
    context takes 0.54 s at 256, 0.39 s at 128 on a loaded core; the release's PyTorch default is 2048)."""
    eval_every: int = 60_000
    """Env steps between held-out evaluations."""
    eval_envs: int = 128
    """Envs of the evaluation env (24 gave R^2 readings +-0.1 apart for one student; training.z_probe)."""
    eval_steps: int = 200
    """Steps per evaluation (10 s)."""
    eval_skip: int = 60
    """Steps at the start of each evaluation episode left out of R^2 (3 s, as policy_audit)."""
    log_every: int = 5
    """Rollouts between log rows."""
    save_every: int = 20
    """Rollouts between checkpoints."""
    torch_threads: int = 1
    """torch threads."""
    seed: int = 0
    """Seed."""
    env: EnvConfig = field(default_factory=lambda: EnvConfig(num_envs=64, tactile=True))


def r2_score(pred: np.ndarray, target: np.ndarray) -> float:
    """Pooled coefficient of determination over every dimension: 1 - SS_res / SS_tot, with SS_tot
    about each dimension's own mean. (K, D) arrays."""
    ss_res = float(((pred - target) ** 2).sum())
    ss_tot = float(((target - target.mean(0)) ** 2).sum())
    return 1.0 - ss_res / max(ss_tot, 1e-12)


class Buffer:
    """FIFO of labelled states. Shapes per sample: obs (99,), proprio (T, 32) float16, tactile
    (T, 48) int8 (values -1/0/1), z (8,), mu (16,) (the teacher's action mean)."""

    def __init__(self, size: int, obs_dim: int, seq: int, z_dim: int, a_dim: int):
        self.size, self.n, self.head = size, 0, 0
        self.obs = np.zeros((size, obs_dim), np.float32)
        self.proprio = np.zeros((size, seq, 32), np.float16)
        self.tactile = np.zeros((size, seq, 48), np.int8)
        self.z = np.zeros((size, z_dim), np.float32)
        self.mu = np.zeros((size, a_dim), np.float32)

    def add(self, obs, proprio, tactile, z, mu) -> None:
        k = len(obs)
        idx = (self.head + np.arange(k)) % self.size
        self.obs[idx], self.proprio[idx], self.tactile[idx] = obs, proprio, tactile
        self.z[idx], self.mu[idx] = z, mu
        self.head = int((self.head + k) % self.size)
        self.n = min(self.n + k, self.size)

    def sample(self, k: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        i = rng.integers(0, self.n, k)
        return (torch.from_numpy(self.obs[i]), torch.from_numpy(self.proprio[i].astype(np.float32)),
                torch.from_numpy(self.tactile[i].astype(np.float32)), torch.from_numpy(self.z[i]),
                torch.from_numpy(self.mu[i]))


def student_env_config(base: EnvConfig, modality: str, long_history: int, long_stride: int,
                       num_envs: int | None = None, seed: int | None = None) -> EnvConfig:
    """A copy of `base` that gives a student's observations (tactile in `modality`, the context's
    long history); with num_envs/seed, a held-out evaluation env (no staggered start)."""
    c = copy.deepcopy(base)
    c.modality, c.tactile, c.long_history, c.long_stride = modality, True, long_history, long_stride
    if num_envs is not None:
        c.num_envs, c.seed, c.stagger_start = num_envs, seed, False
    return c


def _tensors(obs: dict) -> tuple[torch.Tensor, ...]:
    return tuple(torch.from_numpy(obs[k]) for k in ("obs", "priv", "proprio_hist", "tactile_hist"))


@torch.no_grad()
def evaluate_student(student: Student, teacher, env: IHTEnv, steps: int, skip: int, seed: int) -> dict[str, float]:
    """Drive `env` with the student alone for `steps` from a fresh reset; R^2 of z_hat vs the
    teacher's z over samples at least `skip` steps into their episode, and episode statistics."""
    obs, _ = env.reset(seed=seed)
    zs, zh = [], []
    first = np.ones(env.n, bool)            # still in its first episode
    dropped = np.zeros(env.n, bool)
    max_disp = np.zeros(env.n)
    for _ in range(steps):
        o, p, ph, th = _tensors(obs)
        mu, _, z_hat = student(o, ph, th)
        z = teacher.encode(p)
        keep = env.t >= skip
        zs.append(z.numpy()[keep]); zh.append(z_hat.numpy()[keep])
        obs, _, term, trunc, info = env.step(mu.clamp(-1, 1).numpy())
        max_disp[first] = np.maximum(max_disp[first], info["disp"][first])
        dropped |= term & first
        first &= ~(term | trunc)
    zs, zh = np.concatenate(zs), np.concatenate(zh)
    return {"eval/r2_z": r2_score(zh, zs), "eval/mse_z": float(((zh - zs) ** 2).mean()),
            "eval/var_z": float(zs.var(0).mean()), "eval/samples": float(len(zs)),
            "eval/dropped": float(dropped.mean()), "eval/max_disp": float(max_disp.mean())}


def train(cfg: StudentConfig, teacher_path: Path, out: Path, resume: bool = False,
          max_minutes: float | None = None) -> Path:
    check_modality(cfg.modality)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    tck = load_checkpoint(teacher_path, expect_kind="teacher")
    teacher = tck.build()
    for p in teacher.parameters():
        p.requires_grad_(False)
    cfg.env = student_env_config(cfg.env, cfg.modality, cfg.long_history, cfg.long_stride)
    env = IHTEnv(cfg.env)
    eval_env = IHTEnv(student_env_config(cfg.env, cfg.modality, cfg.long_history, cfg.long_stride,
                                         num_envs=cfg.eval_envs, seed=cfg.env.seed + 1000))
    ncfg = NetworkConfig.from_dict({**tck.network.to_dict(), "history": cfg.history,
                                    "long_history": cfg.long_history, "long_stride": cfg.long_stride,
                                    "ff_dim": cfg.ff_dim})
    student = Student(ncfg)
    student.control = copy.deepcopy(teacher.control)   # frozen control policy (and its obs normalizer)
    for p in student.control.parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam(student.encoder.parameters(), lr=cfg.lr)
    steps, n_roll = 0, 0
    if resume and (out / "state.pt").exists():
        student.load_state_dict(load_checkpoint(out / "student.pt").state_dict)
        st = torch.load(out / "state.pt", weights_only=True)
        opt.load_state_dict(st["optimizer"])
        steps, n_roll = st["env_steps"], st["iteration"]
        print(f"resumed at {steps} steps (the buffer starts empty)")
    spec_d = env.spec.to_dict()
    spec_d.update(kind="student", modality=cfg.modality, initial_pose=env.cache.hand_q.reshape(-1, 16).mean(0).tolist())
    spec = PolicySpec.from_dict(spec_d)
    last_eval: dict[str, float] = {}

    def save():
        save_checkpoint(out / "student.pt", student, spec,
                        training={"stage": 2, "config": asdict(cfg), "env_steps": steps, "teacher": str(teacher_path),
                                  "teacher_provenance": tck.provenance, "eval": last_eval})
        torch.save({"optimizer": opt.state_dict(), "env_steps": steps, "iteration": n_roll}, out / "state.pt")

    log = ScalarLogger(out)
    stats = EpisodeStats()
    obs, _ = env.reset(seed=cfg.seed + n_roll)
    N = env.n
    buf = Buffer(cfg.buffer_size, env.spec.obs_dim, env.spec.seq_len, ncfg.z_dim, ncfg.action_dim)
    teacher_drives = np.ones(N, bool)
    t0 = time.time()
    bar = tqdm(total=cfg.total_steps, initial=steps, unit="step", dynamic_ncols=True, mininterval=5)
    acc: dict[str, list] = {"loss_z": [], "loss_a": [], "fit_s": [], "rollout_s": []}
    next_eval = steps + cfg.eval_every
    log_t = time.time()
    while steps < cfg.total_steps:
        r0 = time.time()
        beta = max(0.0, 1.0 - steps / cfg.mix_steps) if cfg.mix_steps > 0 else 0.0
        for _ in range(cfg.horizon):
            o, p, ph, th = _tensors(obs)
            with torch.no_grad():
                mu_t, _, z_t = teacher(o, p)
                mu_s, _, _ = student(o, ph, th)
            buf.add(obs["obs"], obs["proprio_hist"], obs["tactile_hist"], z_t.numpy(), mu_t.numpy())
            drive = torch.where(torch.from_numpy(teacher_drives)[:, None], mu_t, mu_s)
            student.encoder.proprio_norm.update(ph[:, -1])
            obs, _, term, trunc, info = env.step(drive.clamp(-1, 1).numpy())
            stats.add(info.get("episode"))
            done = term | trunc
            teacher_drives[done] = rng.random(int(done.sum())) < beta    # per episode, as DAgger's mixture
            steps += N
        f0 = time.time()
        for _ in range(cfg.updates_per_rollout):
            o, ph, th, z_t, mu_t = buf.sample(cfg.minibatch, rng)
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
        acc["fit_s"].append(time.time() - f0)
        acc["rollout_s"].append(f0 - r0)
        n_roll += 1
        bar.update(N * cfg.horizon)
        if steps >= next_eval:
            student.eval()
            last_eval = evaluate_student(student, teacher, eval_env, cfg.eval_steps, cfg.eval_skip, seed=cfg.seed + 99)
            next_eval += cfg.eval_every
            log.log(steps, last_eval)
            print(f"[stage2 {cfg.modality}] {steps} steps: held-out R^2(z_hat, z) {last_eval['eval/r2_z']:.3f}, "
                  f"drops {last_eval['eval/dropped']:.2f}, "
                  f"max displacement {100 * last_eval['eval/max_disp']:.2f} cm", flush=True)
        if n_roll % cfg.log_every == 0:
            sc = {f"losses/{k}": float(np.mean(v)) for k, v in acc.items() if k.startswith("loss")}
            sc["charts/SPS"] = N * cfg.horizon * cfg.log_every / (time.time() - log_t)
            sc["charts/rollout_s"] = float(np.sum(acc["rollout_s"]))
            sc["charts/fit_s"] = float(np.sum(acc["fit_s"]))
            sc["charts/beta"] = beta
            sc["charts/buffer"] = float(buf.n)
            sc["charts/wall_min"] = (time.time() - t0) / 60
            sc.update(stats.summary())
            acc = {k: [] for k in acc}
            log_t = time.time()
            log.log(steps, sc)
            bar.set_postfix(lz=f"{sc['losses/loss_z']:.4f}", la=f"{sc['losses/loss_a']:.4f}",
                            disp=f"{sc.get('episode/disp', 0) * 100:.2f}cm")
        if n_roll % cfg.save_every == 0:
            save()
        if max_minutes is not None and (time.time() - t0) / 60 > max_minutes:
            break
    student.eval()
    last_eval = evaluate_student(student, teacher, eval_env, cfg.eval_steps, cfg.eval_skip, seed=cfg.seed + 99)
    log.log(steps, last_eval)
    print(f"[stage2 {cfg.modality}] final, {steps} steps: held-out R^2(z_hat, z) {last_eval['eval/r2_z']:.3f}", flush=True)
    save()
    bar.close()
    log.close()
    env.close()
    eval_env.close()
    return out / "student.pt"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="stage-2 tactile/proprio student")
    ap.add_argument("--teacher", type=Path, required=True)
    ap.add_argument("--modality", default="s3_axis")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--total-steps", type=int, default=StudentConfig.total_steps)
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--long-history", type=int, default=StudentConfig.long_history,
                    help="long-context rows (0 = only the recent 30 steps, as the release)")
    ap.add_argument("--long-stride", type=int, default=StudentConfig.long_stride)
    ap.add_argument("--mix-steps", type=int, default=StudentConfig.mix_steps)
    ap.add_argument("--eval-every", type=int, default=StudentConfig.eval_every)
    ap.add_argument("--max-minutes", type=float, default=None)
    ap.add_argument("--overlay", default=None, help="mismatch overlay YAML applied to every env (docs/mismatch.md)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    add_backend_args(ap)
    a = ap.parse_args(argv)
    if a.long_history < 0 or a.long_stride < 1:
        ap.error(f"--long-history must be >= 0 and --long-stride >= 1, got {a.long_history} and {a.long_stride}")
    cfg = StudentConfig(modality=a.modality, total_steps=a.total_steps, seed=a.seed, long_history=a.long_history,
                        long_stride=a.long_stride, mix_steps=a.mix_steps, eval_every=a.eval_every,
                        env=EnvConfig(num_envs=a.num_envs, tactile=True, modality=a.modality, seed=a.seed + 17,
                                      stagger_start=True, overlay=a.overlay, backend=a.backend,
                                      warp_device=a.warp_device))
    print(train(cfg, a.teacher, a.out, resume=a.resume, max_minutes=a.max_minutes))


if __name__ == "__main__":
    main()
