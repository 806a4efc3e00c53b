"""PPO building blocks as pure, shape-documented functions (unit-tested against hand values).

T = horizon, N = envs. Termination (a drop: no future value) and truncation (the time limit:
the episode would have gone on) are kept apart: a truncated step's reward gets gamma * V(final obs)
added (timeout bootstrap), after which both end the GAE recursion.
"""
from __future__ import annotations

import torch


def bootstrap_timeouts(rewards: torch.Tensor, truncated: torch.Tensor, final_values: torch.Tensor,
                       gamma: float) -> torch.Tensor:
    """rewards, truncated (bool), final_values: (T, N) -> rewards + gamma * V(s_final) where truncated."""
    return rewards + gamma * final_values * truncated.to(rewards.dtype)


def gae(rewards: torch.Tensor, values: torch.Tensor, last_values: torch.Tensor, dones: torch.Tensor,
        gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation.

    rewards, values, dones: (T, N) (dones = terminated | truncated at step t, i.e. the obs after step
    t starts a new episode); last_values: (N,) V of the obs after the last step.
    Returns (advantages, returns), each (T, N): A_t = sum_k (gamma lam)^k delta_{t+k} within the
    episode, delta_t = r_t + gamma V_{t+1} (1 - done_t) - V_t; returns = A + V."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(last_values)
    for t in reversed(range(T)):
        next_v = last_values if t == T - 1 else values[t + 1]
        nonterm = 1.0 - dones[t].to(rewards.dtype)
        delta = rewards[t] + gamma * next_v * nonterm - values[t]
        last = delta + gamma * lam * nonterm * last
        adv[t] = last
    return adv, adv + values


def gaussian_log_prob(actions: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """Diagonal Gaussian log density summed over the last axis. (B, A) -> (B,)."""
    var = torch.exp(2 * log_std)
    return (-0.5 * (actions - mu) ** 2 / var - log_std - 0.5 * torch.log(torch.tensor(2 * torch.pi))).sum(-1)


def ppo_losses(new_logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor,
               new_values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor,
               clip: float) -> dict[str, torch.Tensor]:
    """Clipped surrogate and clipped value loss (rl_games style; every tensor (B,)).

    actor = mean(max(-A r, -A clip(r, 1-e, 1+e))), r = exp(new - old);
    critic = mean(max((v - R)^2, (v_old + clip(v - v_old, -e, e) - R)^2)) (no 0.5: the caller weights it);
    approx_kl = mean((r - 1) - log r); clipfrac = mean(|r - 1| > e)."""
    log_ratio = new_logp - old_logp
    ratio = torch.exp(log_ratio)
    actor = torch.max(-advantages * ratio, -advantages * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
    v_clipped = old_values + torch.clamp(new_values - old_values, -clip, clip)
    critic = torch.max((new_values - returns) ** 2, (v_clipped - returns) ** 2).mean()
    with torch.no_grad():
        kl = ((ratio - 1) - log_ratio).mean()
        clipfrac = ((ratio - 1).abs() > clip).float().mean()
    return {"actor": actor, "critic": critic, "approx_kl": kl, "clipfrac": clipfrac}


def bounds_loss(mu: torch.Tensor, bound: float = 1.1) -> torch.Tensor:
    """Penalty on action means outside [-bound, bound]: mean over batch of sum of squared excess."""
    return (torch.clamp(mu - bound, min=0) ** 2 + torch.clamp(-mu - bound, min=0) ** 2).sum(-1).mean()


def adaptive_kl_lr(lr: float, kl: float, target: float, factor: float = 1.5,
                   lr_min: float = 1e-6, lr_max: float = 1e-2) -> float:
    """rl_games' adaptive schedule: lr / factor if kl > 2 target, lr * factor if kl < target / 2."""
    if kl > 2.0 * target:
        lr = lr / factor
    elif kl < 0.5 * target:
        lr = lr * factor
    return float(min(max(lr, lr_min), lr_max))


def explained_variance(values: torch.Tensor, returns: torch.Tensor) -> float:
    """1 - Var(R - V) / Var(R) (nan when Var(R) = 0)."""
    var = returns.var()
    return float("nan") if var == 0 else float(1 - (returns - values).var() / var)
