"""The evaluation's two protocols and paired differences, on hand-made episodes."""
import json
import math

import numpy as np
import pytest

from training.evaluate import comparisons, paired_difference, summarize, write


def ep(policy, env, moved_cm, dropped, reached=False, ttg=math.nan):
    # the paper counts a rollout that moved before it dropped; strict needs > 0.5 cm and no drop
    return {"policy": policy, "condition": "cylinder", "object": "cylinder", "tilt_deg": 0.0, "env": env,
            "paper_success": moved_cm > 0, "strict_success": moved_cm > 0.5 and not dropped,
            "max_distance_m": moved_cm / 100, "dropped": dropped, "drop_time_s": math.nan, "goal_disp_m": 0.04,
            "goal_reached": reached, "time_to_goal_s": ttg, "final_distance_m": moved_cm / 100,
            "avg_velocity_m_s": 0.0}


ROWS = ([ep("s3_axis", 0, 5.0, False, True, 4.0), ep("s3_axis", 1, 6.0, True), ep("s3_axis", 2, 0.3, False),
         ep("s3_axis", 3, 4.0, False, True, 6.0)]
        + [ep("proprio_only", 0, 2.0, False), ep("proprio_only", 1, 7.0, True), ep("proprio_only", 2, 0.0, False),
           ep("proprio_only", 3, 3.0, True)])


def test_paper_and_strict_protocols():
    s = {c["policy"]: c for c in summarize(ROWS)}["s3_axis"]
    assert s["n"] == 4 and s["paper_success"] == 1.0          # every rollout moved before any drop
    assert s["strict_success"] == 0.5                          # env 1 dropped, env 2 moved only 3 mm
    assert s["drop_rate"] == 0.25 and s["goal_reached"] == 0.5 and s["time_to_goal_s"] == 5.0
    assert s["paper_distance_cm"] == pytest.approx(np.mean([5.0, 6.0, 0.3, 4.0]))


def test_paired_difference_by_hand():
    a = [r for r in ROWS if r["policy"] == "s3_axis"]
    b = [r for r in ROWS if r["policy"] == "proprio_only"]
    m, ci, n = paired_difference(a, b, "strict_success")
    d = np.array([1 - 1, 0 - 0, 0 - 0, 1 - 0], float)           # per env: s3 strict - proprio strict
    half = 1.959963984540054 * d.std(ddof=1) / 2
    assert n == 4 and m == pytest.approx(0.25) and ci == pytest.approx((0.25 - half, 0.25 + half))
    c = comparisons(ROWS)[0]
    assert (c["a"], c["b"]) == ("s3_axis", "proprio_only")
    assert c["distance_diff_cm"] == pytest.approx(np.mean([3.0, -1.0, 0.3, 1.0]))


def test_outputs_are_strict_json(tmp_path):
    write(ROWS, tmp_path)
    text = (tmp_path / "summary.json").read_text()
    assert "NaN" not in text
    cells = json.loads(text)["cells"]
    assert {c["policy"] for c in cells} == {"s3_axis", "proprio_only"}
    assert {c["policy"]: c["time_to_goal_s"] for c in cells}["proprio_only"] is None   # no goal reached: null
    assert "s3_axis − proprio_only" in (tmp_path / "table.md").read_text()
