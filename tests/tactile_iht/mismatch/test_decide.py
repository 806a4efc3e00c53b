"""The decisions that turn confident wrong names into ambiguous/unchecked verdicts (decide.py),
on hand-made fit summaries and recordings (no rollouts)."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tactile_iht.mismatch import decide
from tactile_iht.mismatch.library import CONFUSABLE
from tactile_iht.mismatch.recording import WEAK, Recording, excitation_report, object_motion


def _act(before: dict, after: dict) -> dict:
    return {"held_groups_before": before, "held_groups_after": after}


def test_delay_named_actuation_when_the_physics_shift_fits_object_and_tactile():
    s = _act({"q": 9e4, "obj": 1e4, "tac": 2e4, "_all": 1.2e5}, {"q": 1e4, "obj": 6e3, "tac": 1.5e4, "_all": 3.1e4})
    name, ev = decide.delay_name(s, {"obj": 500.0, "tac": 500.0})
    assert name == "actuation_delay" and ev["change"] == pytest.approx(9e3)


def test_delay_named_sensor_when_the_physics_shift_makes_object_worse():
    s = _act({"q": 9e4, "obj": 1e4, "tac": 2e4}, {"q": 1e4, "obj": 1.4e4, "tac": 2.1e4})
    name, ev = decide.delay_name(s, {"obj": 500.0, "tac": 500.0})
    assert name == "sensor_delay" and ev["change"] == pytest.approx(-5e3)


def test_delay_not_separable_within_reproducibility_or_without_streams():
    # the object/tactile change (400) is below the simulation's own non-reproducibility (2000)
    s = _act({"q": 9e4, "obj": 1e4, "tac": 2e4}, {"q": 1e4, "obj": 9.8e3, "tac": 1.98e4})
    assert decide.delay_name(s, {"obj": 1000.0, "tac": 1000.0})[0] == decide.NOT_SEPARABLE
    # ... and below 2 % of their energy (600) even with a zero floor
    assert decide.delay_name(s, {})[0] == decide.NOT_SEPARABLE
    # joint streams only
    name, ev = decide.delay_name(_act({"q": 9e4}, {"q": 1e4}), {})
    assert name == decide.NOT_SEPARABLE and "no object pose" in ev["reason"]


def test_pair_choice():
    pc = decide.pair_choice
    assert pc("tilt", "object_mass", True, True) == "both"
    assert pc("tilt", "object_mass", False, True) == "object_mass"
    assert pc("tilt", "object_mass", True, False) == "tilt"
    # neither adds to the other, both explain alone: ambiguous for tilt/mass (either order) ...
    assert pc("tilt", "object_mass", False, False) == "ambiguous"
    assert pc("object_mass", "tilt", False, False) == "ambiguous"
    # ... but not when the partner does not stand alone
    assert pc("tilt", "object_mass", False, False, other_passes=False) == "tilt"
    assert pc("tilt", "object_mass", False, True, other_passes=False) == "ambiguous"
    # object mass / internal mass: a sprung mass the motion does not excite is extra object mass
    assert pc("object_mass", "internal_mass", False, False) == "ambiguous"
    assert pc("object_mass", "internal_mass", True, False) == "object_mass"
    assert ("object_mass", "internal_mass") in CONFUSABLE
    # other pairs keep the better-BIC winner as before
    assert pc("coulomb", "backlash", False, False) == "coulomb"
    assert pc("coulomb", "backlash", False, True, other_passes=False) == "coulomb"


def test_untestable_object_effects_join_an_ambiguity_of_stand_ins():
    weak = {e: WEAK + "the object barely moves" for e in decide.OBJECT_EFFECTS}
    assert decide.untestable_alternatives(["tilt", "object_mass"], weak) == ["com_offset", "internal_mass"]
    assert decide.untestable_alternatives(["object_mass", "internal_mass"], weak) == ["com_offset"]
    # not for a delay ambiguity, and not when the object moves enough
    assert decide.untestable_alternatives(["actuation_delay", "sensor_delay"], weak) == []
    assert decide.untestable_alternatives(["tilt", "object_mass"], {}) == []


def test_stand_ins_only_with_weak_object_excitation_and_residual_left():
    weak = {"object_mass": WEAK + "x", "com_offset": WEAK + "x", "internal_mass": WEAK + "x"}
    assert decide.stand_ins(["tilt"], ["q"], weak) == ["tilt"]
    assert decide.stand_ins(["contact_friction", "tilt", "drift"], ["tac"], weak) == ["contact_friction", "tilt"]
    assert decide.stand_ins(["tilt"], [], weak) == []                       # fully explained: kept
    assert decide.stand_ins(["actuation_delay"], ["q"], weak) == []         # not a stand-in
    no_pose = {e: "no /object_pose stream: ..." for e in decide.OBJECT_EFFECTS}
    assert decide.stand_ins(["tilt"], ["q"], no_pose) == []                 # bare hand: nothing to stand in for
    assert decide.weak_object_effects(weak) == list(decide.OBJECT_EFFECTS)
    assert decide.weak_object_effects(no_pose) == []


def _rec(obj_amp_m: float, rot_amp_rad: float) -> Recording:
    t = np.arange(0, 6.0, 1 / 300.0)
    tc = np.arange(0, 6.0, 1 / 20.0)
    qc = 0.3 * np.sin(2 * np.pi * 0.5 * tc)[:, None] * np.ones(16)
    q = 0.3 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(16)
    tp = np.arange(0, 6.0, 1 / 240.0)
    s = np.sin(2 * np.pi * 1.0 * tp)
    pos = np.column_stack([0.1 + obj_amp_m * s, np.zeros_like(s), 0.05 + np.zeros_like(s)])
    quat = Rotation.from_rotvec(np.column_stack([rot_amp_rad * s, 0 * s, 0 * s])).as_quat()[:, [3, 0, 1, 2]]
    return Recording("r", tc, qc, t, q, np.zeros_like(q), np.full_like(q, np.nan), t_pose=tp, obj_pos=pos, obj_quat=quat,
                     t_tac=np.arange(0, 6.0, 1 / 78.0), field=1e-5 * np.random.default_rng(0).normal(size=(468, 16, 3)))


def test_excitation_report_flags_a_grasp_only_recording():
    still = _rec(0.002, 0.02)           # 2 mm, 1 deg: grasp only
    disp, rot = object_motion(still)
    assert disp == pytest.approx(0.002, rel=0.1) and rot == pytest.approx(0.02, rel=0.1)
    rep = excitation_report(still)
    for e in decide.OBJECT_EFFECTS:
        assert rep[e].startswith(WEAK) and "lift, tilt and shake" in rep[e]
    assert "contact_friction" not in rep and "actuation_vs_sensor_delay" not in rep
    moved = excitation_report(_rec(0.03, 0.02))    # 30 mm: object effects are excited
    assert not any(e in moved for e in decide.OBJECT_EFFECTS)
    turned = excitation_report(_rec(0.002, 0.4))   # 23 deg
    assert not any(e in turned for e in decide.OBJECT_EFFECTS)


def test_an_added_effect_must_beat_the_reproducibility_floor_in_some_group():
    from tactile_iht.mismatch.analyze import _above_floor
    floor = {"q": 100.0, "obj": 5.0}
    before = {"_all": 1000.0, "q": 900.0, "obj": 100.0}
    # the joints fall by 60 (< 100 of chaos), the object by 3 (< 5): not attributable
    assert not _above_floor(before, {"_all": 937.0, "q": 840.0, "obj": 97.0}, floor)
    # the object falls by 6 (> 5): attributable, even though the joints gain less than their floor
    assert _above_floor(before, {"_all": 934.0, "q": 840.0, "obj": 94.0}, floor)
    # "_all" is not a group: a large total gain spread under each group's floor does not count
    assert not _above_floor(before, {"_all": 800.0, "q": 801.0, "obj": 96.0}, floor)


def test_explained_only_when_every_held_out_group_is_within_the_threshold():
    """issue 17: a delay + dry friction case read `explained` at 23x noise on the joints (most of
    the excess was gone, so no group was `unexplained`). Any group above the threshold is
    `partly_explained`, and the multiple is printed beside the verdict."""
    from tactile_iht.mismatch.analyze import Analysis, residual_line, verdict
    a = Analysis(accepted=[{"effects": [{"effect": "coulomb"}]}])
    a.residual = {"after": {"held": {"q": 23.0, "obj": 1.1}}}
    a.above_threshold = [{"group": "q", "held_rms_norm": 23.0, "threshold": 1.5}]
    assert verdict(a) == "partly_explained"
    assert residual_line(a) == "held-out q 23.0x noise (threshold 1.5x)"
    a.above_threshold = []
    a.residual = {"after": {"held": {"q": 1.2, "obj": 1.1}}}
    assert verdict(a) == "explained" and "largest: q 1.2x noise" in residual_line(a)


def test_a_constant_is_told_apart_from_a_line_in_the_angle():
    from tactile_iht.mismatch.signatures import constant_share, line_share
    rng = np.random.default_rng(0)
    x_t, x_h = rng.uniform(-1, 1, (500, 2)), rng.uniform(-1, 1, (400, 2))
    off = np.array([3.0, 0.0])                       # a reading offset on one joint
    assert constant_share(off + 0 * x_t, off + 0 * x_h) == pytest.approx(1.0)
    assert line_share(off + 0 * x_t, x_t, off + 0 * x_h, x_h) == pytest.approx(1.0)
    slope = np.array([2.0, 1.0])                     # a spring: a line through zero in the angle
    assert constant_share(slope * x_t, slope * x_h) < 0.05
    assert line_share(slope * x_t, x_t, slope * x_h, x_h) == pytest.approx(1.0)


def test_each_parameter_has_its_own_unit():
    # the report's unit column read "0.02 kg, Hz" for the internal mass
    from types import SimpleNamespace
    from tactile_iht.mismatch.analyze import _summary
    from tactile_iht.mismatch.library import BY_NAME
    f = SimpleNamespace(theta=np.array([0.02, 4.0]), se=np.array([0.001, 0.1]), dbic=-50.0, n=100, n_eff=50.0,
                        rss0=2.0, rss=1.0, held_rss0=2.0, held_rss=1.0, held_gain=0.5, blocks={})
    [e] = _summary(f, [BY_NAME["internal_mass"]])["effects"]
    assert e["params"]["m"]["unit"] == "kg" and e["params"]["f"]["unit"] == "Hz"


def test_a_weakly_excited_effect_that_is_named_says_why_both_hold(tmp_path):
    from tactile_iht.mismatch.analyze import Analysis
    from tactile_iht.mismatch.report import write_report
    loc = {"channels": [{"channel": "joint_1.0", "rms": 3.0}], "windows": [], "regimes": {}}
    a = Analysis(verdict="partly_explained", locate={"before": loc, "after": loc},
                 accepted=[{"effects": [{"effect": "object_mass", "unit": "-", "weakly_excited_but_named": "WHY",
                                          "params": {"scale": {"value": 2.0, "ci95": [1.9, 2.1], "unit": "-"}}}],
                            "dbic": -40.0, "held_gain": 0.3}],
                 unidentifiable={"object_mass": "weakly excited: the object barely moves"},
                 above_threshold=[{"group": "q", "held_rms_norm": 3.0, "threshold": 1.5}])
    a.residual = {g: {"train": {"q": 3.0}, "held": {"q": 3.0}} for g in ("before", "after")}
    write_report(a, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "**Verdict: partly_explained** (held-out q 3.0x noise (threshold 1.5x))" in md
    assert "object_mass: named although weakly excited:** WHY" in md
    assert "- object_mass: weakly excited: the object barely moves (named nevertheless" in md
    assert "| object_mass | scale | 2 - |" in md
