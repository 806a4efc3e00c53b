"""GAE, timeout bootstrap, PPO losses and the adaptive-KL schedule against hand-computed values."""
import math

import pytest
import torch

from training.ppo import (adaptive_kl_lr, bootstrap_timeouts, bounds_loss, explained_variance, gae,
                          gaussian_log_prob, ppo_losses)


def test_gae_single_env_no_done():
    # T = 2, gamma 0.5, lambda 0.5; r = [1, 2], V = [0.5, 1.0], V_last = 2
    r = torch.tensor([[1.0], [2.0]])
    v = torch.tensor([[0.5], [1.0]])
    adv, ret = gae(r, v, torch.tensor([2.0]), torch.zeros(2, 1, dtype=torch.bool), 0.5, 0.5)
    d1 = 2.0 + 0.5 * 2.0 - 1.0      # 2.0
    d0 = 1.0 + 0.5 * 1.0 - 0.5      # 1.0
    assert adv[1, 0] == pytest.approx(d1)
    assert adv[0, 0] == pytest.approx(d0 + 0.25 * d1)   # 1.5
    assert torch.allclose(ret, adv + v)


def test_gae_done_cuts_bootstrap_and_recursion():
    r = torch.tensor([[1.0], [2.0]])
    v = torch.tensor([[0.5], [1.0]])
    dones = torch.tensor([[True], [False]])
    adv, _ = gae(r, v, torch.tensor([2.0]), dones, 0.5, 0.5)
    assert adv[0, 0] == pytest.approx(1.0 - 0.5)   # no V_1, no A_1
    assert adv[1, 0] == pytest.approx(2.0)


def test_timeout_bootstrap_adds_discounted_final_value_only_on_truncation():
    r = torch.tensor([[1.0, 1.0]])
    trunc = torch.tensor([[True, False]])
    fv = torch.tensor([[4.0, 4.0]])
    out = bootstrap_timeouts(r, trunc, fv, 0.9)
    assert out.tolist() == [[pytest.approx(1.0 + 3.6), 1.0]]


def test_ppo_losses_hand_values():
    old = torch.log(torch.tensor([0.5, 0.5]))
    new = torch.log(torch.tensor([0.75, 0.25]))   # ratios 1.5, 0.5
    adv = torch.tensor([1.0, -1.0])
    L = ppo_losses(new, old, adv, torch.tensor([1.0, 0.0]), torch.tensor([0.0, 0.0]), torch.tensor([0.5, 1.0]), 0.2)
    # env0: max(-1.5, -1.2) = -1.2 ; env1: max(0.5, 0.8) = 0.8 -> mean -0.2
    assert float(L["actor"]) == pytest.approx(-0.2)
    # values: env0 v=1 (clipped 0.2): max(0.25, 0.09)=0.25 ; env1 v=0: max(1, 1)=1 -> 0.625
    assert float(L["critic"]) == pytest.approx(0.625)
    kl = ((1.5 - 1) - math.log(1.5) + (0.5 - 1) - math.log(0.5)) / 2
    assert float(L["approx_kl"]) == pytest.approx(kl)
    assert float(L["clipfrac"]) == pytest.approx(1.0)


def test_gaussian_log_prob_matches_torch():
    mu = torch.tensor([[0.1, -0.2]])
    ls = torch.tensor([-0.5, 0.3])
    a = torch.tensor([[0.4, 0.0]])
    ref = torch.distributions.Normal(mu, ls.exp()).log_prob(a).sum(-1)
    assert torch.allclose(gaussian_log_prob(a, mu, ls), ref)


def test_adaptive_kl_and_bounds():
    assert adaptive_kl_lr(1e-3, 0.05, 0.016) == pytest.approx(1e-3 / 1.5)
    assert adaptive_kl_lr(1e-3, 0.001, 0.016) == pytest.approx(1.5e-3)
    assert adaptive_kl_lr(1e-3, 0.016, 0.016) == pytest.approx(1e-3)
    assert adaptive_kl_lr(1e-2, 0.0, 0.016) == pytest.approx(1e-2)   # clamped
    assert float(bounds_loss(torch.tensor([[1.2, -1.3, 0.0]]))) == pytest.approx(0.01 + 0.04)
    assert explained_variance(torch.tensor([1.0, 2.0, 3.0]), torch.tensor([1.0, 2.0, 3.0])) == pytest.approx(1.0)
