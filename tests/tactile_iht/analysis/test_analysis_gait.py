"""Poincare sections of phase portraits against hand-computed crossings and spreads."""
import numpy as np
import pytest
from conftest import AMP, SPREAD_PER_SCALE, gait, make_rollout

from tactile_iht.analysis import GaitConfig, InputError, Rollout, rollout_sections, section_crossings, spread_table
from tactile_iht.analysis.gait import finger_means, joint_velocity


def test_crossing_is_linearly_interpolated():
    # v goes 1 -> -1 between samples 1 and 2: f = 1 / (1 - -1) = 0.5.
    t = np.array([0.0, 0.1, 0.2, 0.3])
    q = np.array([0.0, 1.0, 3.0, 2.0])
    v = np.array([2.0, 1.0, -1.0, -2.0])
    tc, qc = section_crossings(t, q, v, "down")
    np.testing.assert_allclose(tc, [0.15])
    np.testing.assert_allclose(qc, [2.0])      # 1 + 0.5 * (3 - 1)
    # Upward: v = -1 -> 3 between samples 0 and 1: f = 1 / 4.
    tc, qc = section_crossings(t[:2], np.array([0.4, 0.8]), np.array([-1.0, 3.0]), "up")
    np.testing.assert_allclose(tc, [0.025])
    np.testing.assert_allclose(qc, [0.5])
    assert len(section_crossings(t, q, v, "up")[0]) == 0


def test_hysteresis_ignores_velocity_flicker():
    t = np.arange(8) * 0.01
    v = np.array([1.0, -0.01, 0.01, -0.01, 1.0, -1.0, 0.01, -0.01])
    q = np.arange(8.0)
    assert len(section_crossings(t, q, v, "down", arm=0.0)[0]) == 4
    tc, _ = section_crossings(t, q, v, "down", arm=0.5)
    np.testing.assert_allclose(tc, [t[0] + 0.01 * 1.0 / 1.01, t[4] + 0.005])


def test_periodic_gait_has_near_zero_spread():
    r = make_rollout(scale=0.0)
    s = rollout_sections(r)
    assert s.velocity_source == "recorded"
    assert np.all(s.counts == 10)
    # Linear interpolation across a peak of a 1 Hz sine at 300 Hz is off by < A (w dt)^2 / 8 = 1.6e-5 rad.
    assert np.all(s.std < 2e-5)
    centre = np.linspace(0.2, 0.8, 16)
    for j in range(16):
        np.testing.assert_allclose(s.points[j], centre[j] + AMP, atol=2e-5)


@pytest.mark.parametrize("velocity", ["recorded", "derivative"])
def test_noisier_gait_spread_matches_hand_value(velocity):
    r = make_rollout(scale=1.0)
    s = rollout_sections(r, GaitConfig(velocity=velocity))
    assert s.velocity_source == velocity
    assert np.all(s.counts == 10)
    np.testing.assert_allclose(s.std, SPREAD_PER_SCALE, rtol=2e-3)
    # Per finger = the same value; a spread larger than the periodic gait's by 3 orders.
    for f, v in finger_means(s.std).items():
        assert v == pytest.approx(SPREAD_PER_SCALE, rel=2e-3), f


def test_derivative_velocity_of_a_sine():
    t, q, qdot = gait(scale=0.0)
    v, src = joint_velocity(t, q, None)
    assert src == "derivative"
    # A quadratic Savitzky-Golay derivative over a symmetric window (k = -7..7, 0.05 s at 300 Hz)
    # is the least-squares slope; on A sin(theta + k x) that slope is A w cos(theta) * G with
    # G = sum(k sin(k x)) / (x sum(k^2)), x = w h (by hand, away from the ends).
    k = np.arange(-7, 8)
    x = 2 * np.pi * 1.0 / 300.0
    gain = np.sum(k * np.sin(k * x)) / (x * np.sum(k**2))
    assert 0.99 < gain < 1.0
    np.testing.assert_allclose(v[20:-20], gain * qdot[20:-20], atol=1e-9)


def test_spread_table_per_policy_and_reference():
    # Proprio-like: deviations scaled 0.1; tactile-like: 0.135 -> +35 % spread (paper: S3-Axis vs Proprio).
    secs = [rollout_sections(make_rollout(f"p{i}", "Proprio-Only", scale=0.1)) for i in range(2)]
    secs += [rollout_sections(make_rollout(f"s{i}", "S3-Axis", scale=0.135)) for i in range(2)]
    rows = spread_table(secs, ("policy",), reference="Proprio-Only")
    assert [r["policy"] for r in rows] == ["Proprio-Only", "S3-Axis"]
    assert rows[0]["n_rollouts"] == 2
    for f in ("index", "middle", "ring", "thumb", "all"):
        assert rows[0][f] == pytest.approx(0.1 * SPREAD_PER_SCALE, rel=5e-3)
        assert rows[1][f] == pytest.approx(0.135 * SPREAD_PER_SCALE, rel=5e-3)
    assert rows[0]["all_vs_ref_pct"] == pytest.approx(0.0, abs=1e-9)
    assert rows[1]["all_vs_ref_pct"] == pytest.approx(35.0, abs=0.5)


def test_still_joint_has_no_spread_and_is_left_out_of_its_finger():
    r = make_rollout(scale=1.0)
    r.q[:, 0] = 0.1
    r.qdot[:, 0] = np.random.default_rng(0).normal(0.0, 0.005, len(r.t))  # encoder-noise speed
    s = rollout_sections(r)
    assert np.isnan(s.std[0])
    assert finger_means(s.std)["index"] == pytest.approx(SPREAD_PER_SCALE, rel=2e-3)


def test_too_short_for_a_gait_cycle():
    r = make_rollout(duration=0.9)
    with pytest.raises(InputError, match=r"r: too short for one gait cycle: in 0\.9. s of joint states no joint crosses the section "
                                          r"q_dot = 0 \(down\) more than 1 time\(s\); need 2"):
        rollout_sections(r)


def test_missing_or_malformed_joint_states():
    with pytest.raises(InputError, match="r: no joint states"):
        rollout_sections(Rollout(name="r", policy="A"))
    t, q, qdot = gait(2.0)
    with pytest.raises(InputError, match=r"q \(600, 15\); expected \(T,\) and \(T, 16\)"):
        rollout_sections(Rollout(name="r", policy="A", t=t, q=q[:, :15]))
    with pytest.raises(InputError, match="not strictly increasing"):
        rollout_sections(Rollout(name="r", policy="A", t=t[::-1], q=q))
    with pytest.raises(InputError, match="recorded joint velocities are missing"):
        rollout_sections(Rollout(name="r", policy="A", t=t, q=q), GaitConfig(velocity="recorded"))


def test_bad_config():
    with pytest.raises(ValueError, match="direction must be 'down' or 'up'"):
        GaitConfig(direction="left")


def test_velocity_noise_makes_no_spurious_crossings():
    # Encoder-like noise on the recorded velocity (sigma 0.05 rad/s at 300 Hz) flickers through
    # zero near peaks and troughs; the arming level keeps one crossing per cycle and the spread stays at
    # the periodic gait's (a shift dt of the crossing moves q by ~A w^2 dt^2 / 2, second order).
    r = make_rollout(scale=0.0)
    r.qdot = r.qdot + np.random.default_rng(0).normal(0.0, 0.05, r.qdot.shape)
    j = 3
    assert len(section_crossings(r.t, r.q[:, j], r.qdot[:, j], "down", arm=0.0)[0]) > 12
    s = rollout_sections(r)
    assert np.all(s.counts == 10)
    assert np.all(s.std < 2e-4)
