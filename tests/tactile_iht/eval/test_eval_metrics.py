"""The paper's metrics on hand-computable trajectories, the Table-I aggregation against
textbook interval values, the CLI on a synthetic bag with a known motion, and bad input."""
import json
import math

import numpy as np
import pytest

from tactile_iht.eval import (GOAL_TOLERANCE_M, Rollout, aggregate, markdown_table, mean_std_ci,
                              translation_metrics, translation_metrics_batch, wilson_interval)
from tactile_iht.eval.__main__ import main as eval_main
from tactile_iht.io import synth


def line(t, v, axis=1, start=(0.0, 0.0, 0.05)):
    p = np.tile(np.asarray(start, float), (len(t), 1))
    p[:, axis] += v * t
    return p


def test_constant_speed_along_plus_y():
    t = np.linspace(0, 10, 2401)  # 240 Hz
    m = translation_metrics(t, line(t, 0.01))
    assert m.success and not m.dropped
    assert m.max_distance_m == pytest.approx(0.10)
    assert m.avg_velocity_m_s == pytest.approx(0.01)
    assert m.mean_velocity_m_s == pytest.approx(0.01)
    assert m.time_to_max_s == pytest.approx(10.0) and m.duration_s == pytest.approx(10.0)
    assert m.goal_reached is None and math.isnan(m.min_goal_distance_m)


def test_wrong_direction_is_no_success():
    t = np.linspace(0, 5, 101)
    m = translation_metrics(t, line(t, -0.01))
    assert not m.success                      # distance 0 is not > 0 (the paper's threshold)
    assert m.max_distance_m == 0.0 and m.avg_velocity_m_s == 0.0
    assert m.final_distance_m == pytest.approx(-0.05)


def test_forward_then_back():
    t = np.linspace(0, 5, 501)
    y = np.where(t <= 3, 0.01 * t, 0.03 - 0.01 * (t - 3))  # 3 cm in 3 s, then 2 cm back
    p = np.column_stack([np.zeros_like(t), y, np.full_like(t, 0.05)])
    m = translation_metrics(t - 7.0, p)                    # any time origin
    assert m.max_distance_m == pytest.approx(0.03)
    assert m.time_to_max_s == pytest.approx(3.0)
    assert m.avg_velocity_m_s == pytest.approx(0.01)
    assert m.final_distance_m == pytest.approx(0.01)
    assert m.mean_velocity_m_s == pytest.approx(0.01 / 5)


def test_time_limit_cuts_the_rollout():
    t = np.linspace(0, 200, 2001)
    m = translation_metrics(t, line(t, 0.001), time_limit_s=120.0)
    assert m.max_distance_m == pytest.approx(0.12)
    assert m.duration_s == pytest.approx(120.0)


def test_a_drop_ends_the_rollout():
    t = np.linspace(0, 4, 401)
    p = line(t, 0.01)
    p[t > 2.0, 2] -= 0.2  # falls off the hand after 2 s (and keeps moving +y while falling)
    p[t > 2.0, 1] += 0.3
    m = translation_metrics(t, p)
    assert m.dropped and m.drop_time_s == pytest.approx(2.01)
    assert m.max_distance_m == pytest.approx(0.02)
    assert m.success


def test_goal_within_2_24_cm():
    assert GOAL_TOLERANCE_M == pytest.approx(0.02236, abs=1e-5)
    t = np.linspace(0, 10, 10001)
    m = translation_metrics(t, line(t, 0.01), goal=(0.0, 0.05, 0.05))
    assert m.goal_reached
    assert m.time_to_goal_s == pytest.approx((0.05 - math.sqrt(0.0005)) / 0.01, abs=2e-3)
    assert m.min_goal_distance_m == pytest.approx(0.0, abs=1e-9)
    far = translation_metrics(t, line(t, 0.001), goal=(0.0, 0.05, 0.05))
    assert far.goal_reached is False and far.min_goal_distance_m == pytest.approx(0.04)


def test_axis_parameter_and_batch_agree_with_single():
    t = np.linspace(0, 2, 201)
    m = translation_metrics(t, line(t, 0.02, axis=0), axis=(1.0, 0.0, 0.0))
    assert m.max_distance_m == pytest.approx(0.04)
    pos = np.stack([line(t, 0.01), line(t, -0.01), line(t, 0.03)])
    alive = np.ones((3, 201), bool)
    alive[2, 101:] = False  # env 2 reset after 1 s
    b = translation_metrics_batch(t, pos, alive)
    np.testing.assert_allclose(b["max_distance_m"], [0.02, 0.0, 0.03])
    np.testing.assert_array_equal(b["success"], [True, False, True])
    assert translation_metrics(t, pos[0]).max_distance_m == pytest.approx(b["max_distance_m"][0])


def test_bad_arrays_are_named():
    t = np.linspace(0, 1, 10)
    with pytest.raises(ValueError, match=r"position must have shape \(T, 3\)"):
        translation_metrics(t, np.zeros((10, 2)))
    with pytest.raises(ValueError, match=r"t must have shape \(10,\)"):
        translation_metrics(t[:5], np.zeros((10, 3)))
    with pytest.raises(ValueError, match="non-decreasing"):
        translation_metrics(t[::-1], np.zeros((10, 3)))
    with pytest.raises(ValueError, match="axis must be a finite non-zero 3-vector"):
        translation_metrics(t, np.zeros((10, 3)), axis=(0, 0, 0))


def test_intervals_match_textbook_values():
    lo, hi = wilson_interval(4, 5)
    assert lo == pytest.approx(0.3755, abs=1e-4) and hi == pytest.approx(0.9638, abs=1e-4)
    assert wilson_interval(0, 5)[0] == 0.0
    m, s, (a, b) = mean_std_ci([1.0, 2.0, 3.0])
    assert (m, s) == (2.0, 1.0)
    assert b - m == pytest.approx(4.302653 / math.sqrt(3), rel=1e-5)  # t_{0.975, 2}


def test_aggregate_uses_successful_rollouts_only():
    t = np.linspace(0, 10, 101)
    rs = [Rollout("s3_axis", "hammer", 15, translation_metrics(t, line(t, v)), f"b{k}")
          for k, v in enumerate([0.01, 0.02, -0.01])]
    rs.append(Rollout("proprio", "hammer", 15, translation_metrics(t, line(t, -0.01)), "b3"))
    rows = aggregate(rs)
    assert [(r.policy, r.n, r.successes) for r in rows] == [("s3_axis", 3, 2), ("proprio", 1, 0)]
    assert rows[0].distance_cm[0] == pytest.approx(15.0)          # mean of 10 and 20 cm
    assert rows[0].distance_cm[1] == pytest.approx(math.sqrt(50))  # sample std
    assert rows[0].velocity_cm_s[0] == pytest.approx(1.5)
    md = markdown_table(rows)
    assert "| 15 deg. | s3_axis | 2/3 (67 %)" in md and "| proprio | 0/1 (0 %) |" in md and "Fail" in md


def test_cli_on_a_bag_with_known_motion(tmp_path):
    synth.write_synthetic_bag(tmp_path / "r1", duration_s=3.0, speed_m_s=0.01,
                              labels={"policy": "scripted", "object": "cylinder", "tilt_deg": "5"},
                              topics=["/object/pose", "/reskin/tactile", "/allegro/joint_states", "/allegro/joint_cmd"])
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "broken_0.mcap").write_bytes(b"garbage")
    code = eval_main([str(tmp_path / "r1"), str(tmp_path / "broken"), "--out", str(tmp_path / "out")])
    assert code == 1  # one bag failed, named on stderr; the other evaluated
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    r = s["rollouts"][0]
    assert (r["policy"], r["object"], r["tilt_deg"]) == ("scripted", "cylinder", 5.0)
    assert r["success"] and r["max_distance_m"] == pytest.approx(0.03) and r["avg_velocity_m_s"] == pytest.approx(0.01)
    assert s["failed"] == [str(tmp_path / "broken")]
    import matplotlib.image as mpimg
    for name in ("displacement.png", "tactile_raster.png", "joints.png"):
        img = mpimg.imread(tmp_path / "out" / "r1" / name)
        assert img.shape[0] > 200 and img[..., :3].std() > 0.05, name  # drawn, not blank
    assert "| 5 deg. | scripted | 1/1 (100 %)" in (tmp_path / "out" / "table.md").read_text()
    assert eval_main([str(tmp_path / "broken"), "--out", str(tmp_path / "out2")]) == 2
