"""End-to-end recoveries on short generated recordings (the generator's labels are only used
here, for scoring)."""
import numpy as np
import pytest
import yaml

from tactile_iht.mismatch.analyze import analyze
from tactile_iht.sim.overlay import apply_overlay, load_overlay
from tactile_iht.mismatch.report import write_report
from tactile_iht.mismatch.synthetic import FLEX, generate
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model


def _pair(scen, eff, seed, dur=8.0, hdur=5.0):
    tr, _ = generate(scen, eff, seed, dur, "excite")
    ho, _ = generate(scen, eff, seed + 1000, hdur, "task")
    return SceneConfig(object=tr.meta["object"]), tr, ho


def test_clean_recording_yields_nothing():
    cfg, tr, ho = _pair("free", {}, 21)
    a = analyze(cfg, [tr], [ho], progress=lambda s: None)
    assert a.accepted == [] and a.verdict == "nothing_missing"


def test_coulomb_named_recovered_and_overlay(tmp_path):
    cfg, tr, ho = _pair("free", {"coulomb": {"Fc": 0.04}}, 22)
    a = analyze(cfg, [tr], [ho], progress=lambda s: None)
    assert a.accepted[0]["effects"][0]["effect"] == "coulomb"
    assert np.mean(a.state.engine.coulomb[FLEX]) == pytest.approx(0.04, rel=0.2)
    assert a.residual["after"]["held"]["q"] < 0.5 * a.residual["before"]["held"]["q"]
    js = write_report(a, tmp_path)
    assert js["top1"] == "coulomb" and (tmp_path / "report.md").exists() and (tmp_path / "residual_channels.png").exists()
    ov = load_overlay(tmp_path / "overlay.yaml")
    m = build_model(SceneConfig(object="none"))
    apply_overlay(m, ov)
    idx = SceneIndex.of(m)
    assert m.dof_frictionloss[idx.dof_hand[1]] == pytest.approx(0.04, rel=0.2)
    assert m.dof_frictionloss[idx.dof_hand[0]] == 0.0 or "joint_0.0" in ov["engine"]["frictionloss"]
    # the plain simulator with the overlay (native frictionloss) matches the held-out recording better
    r0 = _plain_replay_rms(build_model(SceneConfig(object="none")), ho)
    assert _plain_replay_rms(m, ho) < 0.3 * r0


def _plain_replay_rms(m, rec):
    import mujoco
    import mujoco.rollout
    idx = SceneIndex.of(m)
    d = mujoco.MjData(m)
    from tactile_iht.sim.scene import reset_data
    reset_data(m, d, np.median(rec.q[:15], 0))
    st = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
    mujoco.mj_getState(m, d, st, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    tg = np.arange(int(rec.duration * 300) + 2) / 300.0
    u = rec.q_cmd[np.clip(np.searchsorted(rec.t_cmd, tg, side="right") - 1, 0, None)]
    s, _ = mujoco.rollout.rollout(m, d, st, u[None])
    q = s[0, :, 1:1 + m.nq][:, idx.qpos_hand]
    qi = np.stack([np.interp(rec.t_js, tg + 1 / 300.0, q[:, j]) for j in range(16)], 1)
    return float(np.sqrt(np.mean((rec.q - qi) ** 2)))


def test_delay_recovered_from_joints_and_named_with_an_independent_stream():
    # joint streams alone: the value is recovered, the name (actuation vs joint-sensor delay) is
    # reported as ambiguous, not named (a time-invariant system shifts the same either way)
    cfg, tr, ho = _pair("free", {"actuation_delay": {"d": 0.04}}, 24, 6.0, 5.0)
    a = analyze(cfg, [tr], [ho], progress=lambda s: None, only=["actuation_delay", "sensor_delay", "viscous"])
    assert not any(e["effect"].endswith("delay") for x in a.accepted for e in x["effects"])
    assert set(a.ambiguous[0]["alternatives"]) == {"actuation_delay", "sensor_delay"}
    name = a.ambiguous[0]["effects"][0]["effect"]
    assert name in ("actuation_delay", "sensor_delay")
    value = a.state.engine.act_delay if name == "actuation_delay" else a.state.sensor.sensor_delay
    assert value == pytest.approx(0.04, rel=0.2)
    assert any("not separable" in w for w in a.warnings)
    # with the object pose and tactile streams the name is decided: actuation delay. Its value
    # comes out ~20 % low in contact (see docs/mismatch.md), hence the wider tolerance here.
    cfg, tr, ho = _pair("contact", {"actuation_delay": {"d": 0.03}}, 23, 6.0, 5.0)
    a = analyze(cfg, [tr], [ho], progress=lambda s: None, only=["actuation_delay", "sensor_delay", "tilt"])
    assert a.accepted[0]["effects"][0]["effect"] == "actuation_delay"
    assert a.state.engine.act_delay == pytest.approx(0.03, rel=0.3)


def test_sensor_delay_in_contact_named_from_the_object_and_tactile_timing():
    # a joint-sensor delay shifts only the joint stream: the fitted actuation delay would make the
    # object pose / tactile worse, so the tool names the sensor delay (docs/mismatch.md, decide.py)
    cfg, tr, ho = _pair("contact", {"sensor_delay": {"d": 0.03}}, 25, 6.0, 5.0)
    a = analyze(cfg, [tr], [ho], progress=lambda s: None, only=["actuation_delay", "sensor_delay"])
    assert a.accepted[0]["effects"][0]["effect"] == "sensor_delay"
    assert a.accepted[0]["delay_evidence"]["change"] < 0
    assert a.state.sensor.sensor_delay == pytest.approx(0.03, rel=0.2)


def test_joint_stiffness_outside_the_library_is_unexplained_not_named(tmp_path):
    """A joint spring (MuJoCo's joint stiffness in the truth; the library has no such term):
    backlash fits part of it, but what it leaves is a line in the joint angle, so nothing is named."""
    cfg, tr, ho = _pair("free", {"joint_stiffness": {"k": 0.05}}, 24)
    a = analyze(cfg, [tr], [ho], progress=lambda s: None)
    assert a.verdict == "unexplained" and a.accepted == []
    q = [u for u in a.unexplained if u["group"] == "q"]
    assert q and q[0]["line_in_q_share"] >= 0.5 and "outside_library" in q[0]
    assert all("line in the joint angle" in x["reason"] for x in a.ambiguous)
    js = write_report(a, tmp_path)
    assert js["verdict"] == "unexplained" and "a line in each joint's angle" in (tmp_path / "report.md").read_text()


def test_a_com_offset_along_gravity_is_reported_as_not_identified(tmp_path):
    """The benchmark's COM x case (seed 807): the grasp turns the object only a few degrees, and
    gravity in the object frame is mostly along x, so only the COM across gravity can be claimed."""
    from scipy.spatial.transform import Rotation
    truth = np.array([0.008, 0.0, 0.0])
    tr, _ = generate("contact", {"com_offset": {"c": list(truth)}}, 807, 8.0, "excite")
    ho, _ = generate("contact", {"com_offset": {"c": list(truth)}}, 5807, 5.0, "task")
    a = analyze(SceneConfig(object=tr.meta["object"]), [tr], [ho], progress=lambda s: None, only=["com_offset"])
    [e] = a.accepted[0]["effects"]
    assert e["effect"] == "com_offset"
    # gravity (world -z) in the object frame, from the recorded poses
    g = Rotation.from_quat(tr.obj_quat[:, [1, 2, 3, 0]]).inv().apply([0.0, 0.0, -1.0]).mean(axis=0)
    g /= np.linalg.norm(g)
    assert abs(g[0]) > 0.9                                        # the truth lies mostly along gravity
    np.testing.assert_allclose(np.abs(e["not_identified"]["direction"]), np.abs(g), atol=0.01)
    est = a.state.engine.com_offset
    assert abs(est @ g) < 1e-6                                     # nothing claimed along gravity
    across = truth - (truth @ g) * g                               # what the recording can show: 2.7 mm
    assert np.linalg.norm(est - across) < 0.3 * np.linalg.norm(across)
    write_report(a, tmp_path)
    assert "com_offset: not identified:" in (tmp_path / "report.md").read_text()


def test_a_per_joint_encoder_offset_is_named_with_its_values():
    """issue 17 item 6: a calibration error on six joints (the truth: MuJoCo's joint `ref`, which the
    position servo and the reading share; the tool: its PD bias and reading shift) is named
    encoder_offset with every injected value within 20 %."""
    o = np.zeros(16)
    o[[1, 5, 9, 13, 2, 6]] = [0.05, -0.04, 0.06, 0.05, 0.04, -0.05]
    eff = {"encoder_offset": {"o": o.tolist(), "joints": list(range(16))}}
    tr, _ = generate("free", eff, 24, 8.0, "excite")
    ho, _ = generate("free", eff, 1024, 5.0, "task")
    a = analyze(SceneConfig(object="none"), [tr], [ho], progress=lambda s: None)
    assert a.accepted[0]["effects"][0]["effect"] == "encoder_offset"
    inj = np.flatnonzero(o)
    np.testing.assert_allclose(a.state.engine.encoder_offset[inj], o[inj], rtol=0.2)
    assert np.all(np.abs(a.state.engine.encoder_offset[o == 0]) < 0.01)   # measured: 0.0081 at most
    assert a.verdict == ("partly_explained" if a.above_threshold else "explained")


def test_delay_with_dry_friction_both_within_20_percent():
    """issue 17 item 6: an actuation delay (30 ms) with dry friction (0.03 N*m) on a free hand. The
    greedy rounds held the delay found first (32 ms) while fitting the friction, which came out 25 %
    low; the joint refit of everything fitted (analyze._polish) gives both within 20 %. The delay's
    name stays ambiguous (joint streams alone cannot tell actuation from sensor delay)."""
    eff = {"actuation_delay": {"d": 0.03}, "coulomb": {"Fc": 0.03}}
    tr, _ = generate("free", eff, 410, 12.0, "excite")
    ho, _ = generate("free", eff, 5410, 6.0, "task")
    a = analyze(SceneConfig(object="none"), [tr], [ho], progress=lambda s: None)
    assert [e["effect"] for x in a.accepted for e in x["effects"]] == ["coulomb"]
    assert set(a.ambiguous[0]["alternatives"]) == {"actuation_delay", "sensor_delay"}
    assert max(a.state.engine.act_delay, a.state.sensor.sensor_delay) == pytest.approx(0.03, rel=0.2)
    fitted = a.ambiguous[0]["effects"][0]["effect"]                  # the report shows the refitted value
    assert a.ambiguous[0]["estimates"][fitted]["d"] == pytest.approx(0.03, rel=0.2)
    np.testing.assert_allclose(a.state.engine.coulomb[FLEX], 0.03, rtol=0.2)
    # honest verdict: the held-out joints are left above noise (model-form error), so not `explained`
    assert a.verdict == ("partly_explained" if a.above_threshold else "explained")


def test_a_reading_offset_the_servo_does_not_see_is_described_as_a_constant_not_a_torque():
    """issue 17: a constant reading offset on one joint (added to the recorded angles, the servo on
    the true angle: not the library's encoder offset) was abstained on but described as "a
    position-dependent torque"."""
    tr, _ = generate("free", {}, 24, 8.0, "excite")
    ho, _ = generate("free", {}, 1024, 5.0, "task")
    for r in (tr, ho):
        r.q = r.q.copy()
        r.q[:, 5] += 0.02
    a = analyze(SceneConfig(object="none"), [tr], [ho], progress=lambda s: None)
    assert a.verdict == "unexplained" and a.accepted == []
    [q] = [u for u in a.unexplained if u["group"] == "q"]
    assert q["constant_share"] >= 0.9 and q["structure"].startswith("a constant offset in each joint's reading")
    assert "torque" not in q["outside_library"].split("(")[0]
