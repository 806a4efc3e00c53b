"""Signature statistics on hand-built signals with known answers."""
import numpy as np
import pytest

from tactile_iht.mismatch import signatures as S
from tactile_iht.mismatch.model import play


def test_lag_xcorr_recovers_shift():
    dt = 1 / 300
    t = np.arange(0, 10, dt)
    x = np.sin(2 * np.pi * 0.7 * t) + 0.5 * np.sin(2 * np.pi * 1.9 * t + 1)
    y = np.interp(t - 0.037, t, x)  # y trails x by 37 ms
    lag, c = S.lag_xcorr(x, y, dt, 0.2)
    assert lag == pytest.approx(0.037, abs=1e-3) and c > 0.99


def test_n_eff_white_and_ar1():
    rng = np.random.default_rng(0)
    w = rng.standard_normal(20000)
    assert S.n_eff(w) == pytest.approx(20000, rel=0.05)
    a = np.zeros(20000)
    for k in range(1, len(a)):
        a[k] = 0.9 * a[k - 1] + w[k]
    assert S.n_eff(a) == pytest.approx(20000 * 0.1 / 1.9, rel=0.15)


def test_sign_regression_separates_coulomb_and_viscous():
    rng = np.random.default_rng(1)
    v = np.sin(np.linspace(0, 40, 6000)) * 0.5
    coul = S.sign_regression(0.05 * np.tanh(v / 0.02) + 0.002 * rng.standard_normal(6000), v)
    visc = S.sign_regression(0.1 * v + 0.002 * rng.standard_normal(6000), v)
    assert coul["coef"][0] == pytest.approx(0.05, rel=0.05) and abs(coul["coef"][1]) < 0.01
    assert visc["coef"][1] == pytest.approx(0.1, rel=0.05) and abs(visc["coef"][0]) < 0.005


def test_reversal_ratio():
    fs = 300
    t = np.arange(0, 20, 1 / fs)
    v = np.sin(2 * np.pi * 0.5 * t)
    r = np.zeros_like(t) + 0.01
    flips = np.flatnonzero(np.diff(np.sign(v)) != 0) + 1
    for k in flips:
        r[k:k + 30] = 1.0          # residual right after each reversal (backlash-like)
    assert S.reversal_ratio(r, v, fs) > 5
    assert S.reversal_ratio(np.full_like(t, 0.3), v, fs) == pytest.approx(1.0)


def test_loop_area_and_play_operator():
    th = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    assert S.loop_area(np.cos(th), np.cos(th)) < 1e-6           # single-valued map: no loop
    assert S.loop_area(np.cos(th), np.sin(th)) == pytest.approx(np.pi / 4, rel=1e-3)
    x = np.array([0.0, 1.0, 2.0, 1.5, 1.0, 0.0])
    y = play(x[:, None], 0.5)[:, 0]
    assert y.tolist() == [0.0, 0.5, 1.5, 1.5, 1.5, 0.5]   # hand-computed: holds inside the +-0.5 band
    assert S.loop_area(*[np.r_[a, a[::-1]] for a in (np.sin(th), play(np.sin(th)[:, None], 0.2)[:, 0])]) >= 0


def test_psd_peak_trend_flat_top_ljung_box():
    rng = np.random.default_rng(2)
    fs = 240
    t = np.arange(0, 30, 1 / fs)
    f, prom = S.psd_peak(np.sin(2 * np.pi * 4.0 * t) + 0.3 * rng.standard_normal(len(t)), fs)
    assert f == pytest.approx(4.0, abs=0.3) and prom > 20
    slope, tstat = S.trend(2e-7 * t + 1e-7 * rng.standard_normal(len(t)), t)
    assert slope == pytest.approx(2e-7, rel=0.05) and tstat > 10
    s = np.sin(t)
    assert S.flat_top(np.clip(s, -0.7, 0.7)) > 0.3 and S.flat_top(s) < 0.05
    assert S.ljung_box_p(rng.standard_normal(3000)) > 0.01
    assert S.ljung_box_p(np.cumsum(rng.standard_normal(3000))) < 1e-6


def test_crosstalk_score():
    rng = np.random.default_rng(3)
    pred = rng.standard_normal((2000, 4))
    K = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], float)
    assert S.crosstalk_score(0.3 * pred @ K.T + 0.01 * rng.standard_normal((2000, 4)), pred, K) > 0.9
    assert abs(S.crosstalk_score(rng.standard_normal((2000, 4)), pred, K)) < 0.1


def test_line_share_of_a_line_in_q_and_of_noise():
    from tactile_iht.mismatch.signatures import line_share
    rng = np.random.default_rng(0)
    n = 20000
    q_tr, q_he = rng.uniform(-1, 1, (n, 2)), rng.uniform(-1, 1, (n, 2))
    # residual = 0.6 (q - 0.2) + unit noise: the line's share of the held-out energy is
    # E[(0.6 (q - 0.2))^2] / (that + 1) with q ~ U(-1, 1): 0.36 (1/3 + 0.04) = 0.1344 -> 0.1344 / 1.1344
    line = lambda q: 0.6 * (q - 0.2)
    r_tr, r_he = line(q_tr) + rng.normal(0, 1, (n, 2)), line(q_he) + rng.normal(0, 1, (n, 2))
    assert line_share(r_tr, q_tr, r_he, q_he) == pytest.approx(0.1344 / 1.1344, abs=0.01)
    # pure noise: nothing to remove (a line fitted on other data removes nothing, slightly negative)
    assert abs(line_share(rng.normal(0, 1, (n, 2)), q_tr, rng.normal(0, 1, (n, 2)), q_he)) < 0.005
