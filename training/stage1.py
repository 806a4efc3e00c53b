"""Stage 1: PPO teacher with privileged information (facts 2.1; rl_feasibility.md settings).

    python -m training.stage1 --out training/runs/teacher --total-steps 2000000 [--resume]

Writes <out>/teacher.pt (the policy checkpoint), <out>/state.pt (optimizer + counters, for
--resume), <out>/scalars.csv and <out>/tb (TensorBoard).
"""
from __future__ import annotations

import argparse
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from tactile_iht.envs.config import EnvConfig, add_backend_args
from tactile_iht.envs.iht_env import PRIV_DIM, IHTEnv
from tactile_iht.envs.rewards import curriculum_scale, parse_reward_override
from tactile_iht.policy.checkpoint import save_checkpoint
from tactile_iht.policy.networks import NetworkConfig, Teacher

from .logger import EpisodeStats, ScalarLogger
from .ppo import (adaptive_kl_lr, bootstrap_timeouts, bounds_loss, explained_variance, gae, gaussian_log_prob,
                  ppo_losses)


@dataclass
class PPOConfig:
    """Stage-1 hyperparameters."""

    total_steps: int = 2_000_000
    """Control steps (all envs) to train for."""
    horizon: int = 32
    """Rollout length per iteration."""
    epochs: int = 4
    """Passes over each batch."""
    minibatch: int = 1024
    """Samples per gradient step."""
    lr: float = 3e-4
    """Initial Adam learning rate (adapted by KL)."""
    kl_target: float = 0.016
    """Adaptive-KL target."""
    gamma: float = 0.99
    """Discount."""
    lam: float = 0.95
    """GAE lambda."""
    clip: float = 0.2
    """PPO ratio and value clip."""
    critic_coef: float = 2.0
    """Value loss weight (the release's 0.5 * 4)."""
    entropy_coef: float = 0.0
    """Entropy bonus."""
    bounds_coef: float = 1e-3
    """Penalty on |mu| > 1.1."""
    grad_norm: float = 1.0
    """Gradient norm clip."""
    reward_scale: float = 0.01
    """The release multiplies rewards by 0.01 before GAE."""
    log_every: int = 5
    """Iterations between log rows."""
    save_every: int = 20
    """Iterations between checkpoints."""
    torch_threads: int = 1
    """torch threads during the rollout (the env uses its own worker threads)."""
    update_threads: int = 0
    """torch threads during the PPO update, when the env's workers are idle (0: one per core)."""
    seed: int = 0
    """Torch seed."""
    curriculum: dict = field(default_factory=dict)
    """Reward-scale schedules {RewardConfig field: (init, final, start, end)} in agent steps (the
    release's curriculum form, facts 1.9); applied to env.cfg.reward before every iteration."""
    env: EnvConfig = field(default_factory=lambda: EnvConfig(num_envs=64, tactile=False))
    net: NetworkConfig = field(default_factory=lambda: NetworkConfig(priv_dim=PRIV_DIM))


def save_state(out: Path, net, opt, it: int, steps: int, lr: float, cfg: PPOConfig, spec) -> None:
    save_checkpoint(out / "teacher.pt", net, spec, training={"stage": 1, "config": asdict(cfg), "iteration": it,
                                                              "env_steps": steps})
    torch.save({"optimizer": opt.state_dict(), "iteration": it, "env_steps": steps, "lr": lr}, out / "state.pt")


def train(cfg: PPOConfig, out: Path, resume: bool = False, max_minutes: float | None = None) -> Path:
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    env = IHTEnv(cfg.env)
    net = Teacher(cfg.net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    it, steps, lr = 0, 0, cfg.lr
    if resume and (out / "state.pt").exists():
        from tactile_iht.policy.checkpoint import load_checkpoint
        net.load_state_dict(load_checkpoint(out / "teacher.pt").state_dict)
        st = torch.load(out / "state.pt", weights_only=True)
        opt.load_state_dict(st["optimizer"])
        it, steps, lr = st["iteration"], st["env_steps"], st["lr"]
        print(f"resumed at iteration {it}, {steps} steps")
    log = ScalarLogger(out)
    stats = EpisodeStats()
    obs, _ = env.reset(seed=cfg.seed + it)
    N, T = env.n, cfg.horizon
    t0 = time.time()
    bar = tqdm(total=cfg.total_steps, initial=steps, unit="step", dynamic_ncols=True, mininterval=5)
    term_sums: dict[str, float] = {}
    while steps < cfg.total_steps:
        it_start = time.time()
        for name, sched in cfg.curriculum.items():
            setattr(env.cfg.reward, name, curriculum_scale(tuple(sched), steps))
        buf = {k: [] for k in ("obs", "priv", "act", "logp", "val", "rew", "done", "trunc", "final_val", "mu")}
        net.eval()
        for t in range(T):
            o = torch.from_numpy(obs["obs"])
            p = torch.from_numpy(obs["priv"])
            with torch.no_grad():
                mu, v, _ = net(o, p)
                std = torch.exp(net.control.log_std)
                a = mu + std * torch.randn_like(mu)
                logp = gaussian_log_prob(a, mu, net.control.log_std)
            obs, r, term, trunc, info = env.step(a.clamp(-1, 1).numpy())
            fv = torch.zeros(N)
            if trunc.any():
                with torch.no_grad():
                    fo = info["final_obs"]
                    _, fvn, _ = net(torch.from_numpy(fo["obs"]), torch.from_numpy(fo["priv"]))
                    fv = net.control.value_norm.denormalize(fvn[:, None])[:, 0] * torch.from_numpy(trunc).float()
            stats.add(info.get("episode"))
            for k, v_ in info["terms"].items():
                term_sums[k] = term_sums.get(k, 0.0) + float(np.mean(v_))
            buf["obs"].append(o); buf["priv"].append(p); buf["act"].append(a); buf["logp"].append(logp)
            buf["val"].append(net.control.value_norm.denormalize(v[:, None])[:, 0]); buf["mu"].append(mu)
            buf["rew"].append(torch.from_numpy(r).float() * cfg.reward_scale)
            buf["done"].append(torch.from_numpy(term | trunc)); buf["trunc"].append(torch.from_numpy(trunc))
            buf["final_val"].append(fv)
        steps += N * T
        rollout_s = time.time() - it_start
        with torch.no_grad():
            _, lv, _ = net(torch.from_numpy(obs["obs"]), torch.from_numpy(obs["priv"]))
            last_v = net.control.value_norm.denormalize(lv[:, None])[:, 0]
        B = {k: torch.stack(v) for k, v in buf.items()}
        rew = bootstrap_timeouts(B["rew"], B["trunc"], B["final_val"], cfg.gamma)
        adv, ret = gae(rew, B["val"], last_v, B["done"], cfg.gamma, cfg.lam)
        flat = lambda x: x.reshape(N * T, *x.shape[2:])
        o_, p_, a_, lp_, v_, adv_, ret_ = map(flat, (B["obs"], B["priv"], B["act"], B["logp"], B["val"], adv, ret))
        # normalizers see the rollout data before the update (frozen during rollouts)
        net.control.obs_norm.update(o_)
        net.priv_norm.update(p_)
        net.control.value_norm.update(ret_[:, None])
        vn = net.control.value_norm
        ret_n = vn(ret_[:, None])[:, 0].float()
        old_vn = vn(v_[:, None])[:, 0].float()
        net.train()
        torch.set_num_threads(cfg.update_threads or os.cpu_count() or 1)
        kls, logs = [], {}
        for ep in range(cfg.epochs):
            perm = torch.randperm(N * T)
            for s in range(0, N * T, cfg.minibatch):
                idx = perm[s:s + cfg.minibatch]
                mu, v, _ = net(o_[idx], p_[idx])
                nlp = gaussian_log_prob(a_[idx], mu, net.control.log_std)
                a_n = adv_[idx]
                a_n = (a_n - a_n.mean()) / (a_n.std() + 1e-8)
                L = ppo_losses(nlp, lp_[idx], a_n, v, old_vn[idx], ret_n[idx], cfg.clip)
                ent = (net.control.log_std + 0.5 * np.log(2 * np.pi * np.e)).sum()
                loss = L["actor"] + cfg.critic_coef * L["critic"] - cfg.entropy_coef * ent + cfg.bounds_coef * bounds_loss(mu)
                opt.zero_grad()
                loss.backward()
                gn = torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_norm)
                opt.step()
                kls.append(float(L["approx_kl"]))
                for k in ("actor", "critic", "approx_kl", "clipfrac"):
                    logs.setdefault(k, []).append(float(L[k].detach()))
                logs.setdefault("grad_norm", []).append(float(gn))
            lr = adaptive_kl_lr(lr, float(np.mean(kls[-max(1, (N * T) // cfg.minibatch):])), cfg.kl_target)
            for g in opt.param_groups:
                g["lr"] = lr
        torch.set_num_threads(cfg.torch_threads)
        update_s = time.time() - it_start - rollout_s
        it += 1
        bar.update(N * T)
        if it % cfg.log_every == 0:
            sps = N * T / (time.time() - it_start)
            sc = {f"losses/{k}": float(np.mean(v)) for k, v in logs.items()}
            sc.update({"losses/explained_variance": explained_variance(old_vn, ret_n), "charts/lr": lr,
                       "charts/SPS": sps, "charts/env_SPS": N * T / rollout_s, "charts/update_s": update_s,
                       "charts/std": float(torch.exp(net.control.log_std).mean()),
                       "charts/wall_min": (time.time() - t0) / 60})
            sc.update({f"reward/{k}": v / (T * cfg.log_every) for k, v in term_sums.items()})
            sc.update({f"curriculum/{k}": getattr(env.cfg.reward, k) for k in cfg.curriculum})
            term_sums = {}
            sc.update(stats.summary())
            log.log(steps, sc)
            bar.set_postfix(disp=f"{sc.get('episode/disp', 0) * 100:.2f}cm", drop=f"{sc.get('episode/dropped', 0):.2f}",
                            sps=f"{sps:.0f}")
        if it % cfg.save_every == 0 or steps >= cfg.total_steps:
            save_state(out, net, opt, it, steps, lr, cfg, env.spec)
        if max_minutes is not None and (time.time() - t0) / 60 > max_minutes:
            save_state(out, net, opt, it, steps, lr, cfg, env.spec)
            break
    save_state(out, net, opt, it, steps, lr, cfg, env.spec)
    bar.close()
    log.close()
    env.close()
    return out / "teacher.pt"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description="stage-1 PPO teacher")
    ap.add_argument("--out", type=Path, default=Path("training/runs/teacher"))
    ap.add_argument("--total-steps", type=int, default=PPOConfig.total_steps)
    ap.add_argument("--num-envs", type=int, default=128)
    ap.add_argument("--horizon", type=int, default=PPOConfig.horizon)
    ap.add_argument("--epochs", type=int, default=PPOConfig.epochs)
    ap.add_argument("--minibatch", type=int, default=PPOConfig.minibatch)
    ap.add_argument("--friction-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="override the friction randomization range (default: the release's 0.3-3.0)")
    ap.add_argument("--reward", action="append", default=[], metavar="NAME=V|NAME=init,final,start,end",
                    help="override a reward scale, or schedule it over agent steps (repeatable)")
    ap.add_argument("--max-minutes", type=float, default=None)
    ap.add_argument("--update-threads", type=int, default=PPOConfig.update_threads,
                    help="torch threads in the PPO update (0: one per core)")
    ap.add_argument("--no-randomization", action="store_true", help="nominal physics (debugging)")
    ap.add_argument("--overlay", default=None, help="mismatch overlay YAML applied to every env (docs/mismatch.md)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    add_backend_args(ap)
    a = ap.parse_args(argv)
    cfg = PPOConfig(total_steps=a.total_steps, horizon=a.horizon, epochs=a.epochs, minibatch=a.minibatch, seed=a.seed,
                    update_threads=a.update_threads, env=EnvConfig(num_envs=a.num_envs, tactile=False, seed=a.seed, stagger_start=True,
                                  backend=a.backend, warp_device=a.warp_device))
    cfg.env.randomization.enabled = not a.no_randomization
    if a.friction_range is not None:
        cfg.env.randomization.friction_range = tuple(a.friction_range)
    for text in a.reward:
        name, value = parse_reward_override(text)
        if isinstance(value, tuple):
            cfg.curriculum[name] = value
        else:
            setattr(cfg.env.reward, name, value)
    cfg.env.overlay = a.overlay
    cfg.env.validate()
    print(train(cfg, a.out, resume=a.resume, max_minutes=a.max_minutes))


if __name__ == "__main__":
    main()
