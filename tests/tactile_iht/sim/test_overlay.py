"""The overlay as a file the simulator accepts: validation errors that name the problem, the
compiled model carrying exactly the overlay's values, and the streaming sensor (sim_node publishes
sample by sample) equal to the tool's own sensor formulas applied to the whole stream."""
import numpy as np
import pytest
import yaml

from tactile_iht import constants as C
from tactile_iht.mismatch.model import play
from tactile_iht.sim.overlay import SensorStream, apply_overlay, build_overlay_model, load_overlay
from tactile_iht.sim.sensor_effects import crosstalk_kernel
from tactile_iht.sim.objects import get_object
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model

J2 = C.JOINT_NAMES[2]
OV = {"mismatch_overlay": 1,
      "engine": {"torque_scale": {J2: 0.8}, "frictionloss": {J2: 0.05}, "command_delay_s": 0.02},
      "object": {"mass_scale": 1.5, "pad_friction": 0.4},
      "sensor": {}}


def write(tmp_path, ov, name="overlay.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(ov) if not isinstance(ov, str) else ov)
    return p


@pytest.mark.parametrize("content,msg", [
    (None, "does not exist"),
    ("engine: [1, 2\n", "is not valid YAML"),
    ({"engine": {}}, "not a mismatch overlay"),
    ({"mismatch_overlay": 2}, "not a mismatch overlay"),
    ({"mismatch_overlay": 1, "engin": {}}, "unknown section(s) ['engin']"),
    ({"mismatch_overlay": 1, "engine": {"torque_scal": {J2: 0.8}}}, "unknown key(s) ['torque_scal'] in section 'engine'"),
    ({"mismatch_overlay": 1, "engine": {"frictionloss": {"joint_99.0": 0.1}}}, "unknown joints ['joint_99.0']"),
    ({"mismatch_overlay": 1, "engine": {"torque_scale": {J2: -1.0}}}, "engine.torque_scale must be > 0"),
    ({"mismatch_overlay": 1, "object": {"mass_scale": "heavy"}}, "object.mass_scale must be a finite number"),
    ({"mismatch_overlay": 1, "object": {"com_offset": [0.0, 0.01]}}, "object.com_offset must be a list of 3"),
    ({"mismatch_overlay": 1, "sensor": {"backlash_switch_nm": 0.0}}, "sensor.backlash_switch_nm must be > 0"),
])
def test_bad_overlay_files_name_the_file_and_the_problem(tmp_path, content, msg):
    p = tmp_path / "missing.yaml" if content is None else write(tmp_path, content)
    with pytest.raises(ValueError) as e:
        load_overlay(p)
    assert msg in str(e.value) and str(p) in str(e.value), str(e.value)


def test_model_carries_exactly_the_overlay(tmp_path):
    ov = load_overlay(write(tmp_path, OV))
    cfg = SceneConfig(object="cylinder_train")
    base, m = build_model(cfg), build_overlay_model(cfg, ov)
    ix = SceneIndex.of(m)
    a, dof = ix.act_hand[2], ix.dof_hand[2]
    # the release's PD (kp 3, kd 0.1, 0.7 N*m) scaled by 0.8 on joint 2 only
    assert m.actuator_gainprm[a, 0] == pytest.approx(2.4)
    np.testing.assert_allclose(m.actuator_biasprm[a, :3], [0.0, -2.4, -0.08])
    np.testing.assert_allclose(m.actuator_forcerange[a], [-0.56, 0.56])
    others = np.delete(ix.act_hand, 2)
    np.testing.assert_array_equal(m.actuator_gainprm[others], base.actuator_gainprm[others])
    expect_fl = np.zeros(16)
    expect_fl[2] = 0.05
    np.testing.assert_array_equal(m.dof_frictionloss[ix.dof_hand], expect_fl)
    assert m.dof_frictionloss[dof] == 0.05
    assert m.body_mass[ix.obj_body] == pytest.approx(1.5 * get_object("cylinder_train").mass)
    np.testing.assert_allclose(m.body_inertia[ix.obj_body], 1.5 * base.body_inertia[ix.obj_body])
    assert m.geom_friction[ix.pad_geom, 0] == 0.4 and m.geom_priority[ix.pad_geom] == 1
    np.testing.assert_allclose(m.actuator_delay[ix.act_hand], 0.02)
    np.testing.assert_array_equal(base.actuator_delay, 0.0)


def test_sensor_stream_equals_the_tools_sensor_model_on_the_whole_stream():
    rng = np.random.default_rng(0)
    xt, hw, drift, sat = 0.2, 2e-6, 5e-7, 4e-5
    ov = {"mismatch_overlay": 1, "sensor": {"backlash_rad": {J2: 0.01}, "taxel_crosstalk": xt,
                                            "hysteresis_t": hw, "drift_t_per_s": drift, "saturation_t": sat}}
    n = 60
    t = 0.5 + np.arange(n) / 78.0
    field = np.cumsum(rng.normal(0, 3e-6, (n, 16, 3)), axis=0)
    q, tau = rng.normal(0, 0.3, (n, 16)), rng.normal(0, 0.01, (n, 16))
    st = SensorStream(ov)
    f_stream = np.stack([st.field(t[k], field[k]) for k in range(n)])
    q_stream = np.stack([st.joints(t[k], q[k], q[k], tau[k])[0] for k in range(n)])
    # the whole stream at once: cross-talk, the vectorised play operator, drift from t[0], clip
    f = field + xt * np.einsum("ki,tia->tka", crosstalk_kernel(), field)
    f = play(f.reshape(n, -1), hw).reshape(f.shape) + drift * (t - t[0])[:, None, None]
    np.testing.assert_allclose(f_stream, np.clip(f, -sat, sat), rtol=0, atol=1e-15)
    # backlash by hand on joint 2 only: q - beta tanh(tau / 2 mN*m), the tool's switch
    np.testing.assert_allclose(q_stream[:, 2], q[:, 2] - 0.01 * np.tanh(tau[:, 2] / 0.002))
    np.testing.assert_array_equal(np.delete(q_stream, 2, 1), np.delete(q, 2, 1))
    # a fitted switch width (sensor.backlash_switch_nm) replaces the default
    wide = SensorStream({"mismatch_overlay": 1, "sensor": {"backlash_rad": {J2: 0.01}, "backlash_switch_nm": 0.004}})
    q_wide = np.stack([wide.joints(t[k], q[k], q[k], tau[k])[0] for k in range(n)])
    np.testing.assert_allclose(q_wide[:, 2], q[:, 2] - 0.01 * np.tanh(tau[:, 2] / 0.004))


def test_sensor_stream_delay_reports_the_state_of_t_minus_d():
    st = SensorStream({"mismatch_overlay": 1, "sensor": {"joint_state_delay_s": 0.01}})
    dt = 1 / 300
    t = np.arange(0, 40) * dt
    q = np.sin(7 * t)[:, None] * np.linspace(0.1, 1.6, 16)[None]
    out = np.stack([st.joints(t[k], q[k], 2 * q[k], 3 * q[k])[0] for k in range(len(t))])
    # t - 0.01 s by linear interpolation on the physics grid; before t = 0.01 s the first sample
    expect = np.stack([np.interp(np.maximum(t - 0.01, 0.0), t, q[:, j]) for j in range(16)], axis=1)
    np.testing.assert_allclose(out, expect, atol=1e-12)
    assert np.abs(out - q).max() > 0.01   # the delay is visible


def test_overlay_com_offset_composes_with_the_config_and_reaches_the_dynamics(tmp_path):
    """The overlay's COM goes into the spec with the config's own (the compiled object, "simple",
    could not take it afterwards): the model equals build_model at the summed offset, and
    apply_overlay on a compiled model refuses it by name."""
    ov = load_overlay(write(tmp_path, {"mismatch_overlay": 1, "object": {"com_offset": [0.004, 0.0, 0.002],
                                                                          "mass_scale": 1.2}}))
    cfg = SceneConfig(object="cylinder_train", com_offset=(0.0, 0.003, 0.0))
    m = build_overlay_model(cfg, ov)
    want = build_model(SceneConfig(object="cylinder_train", com_offset=(0.004, 0.003, 0.002)))
    ix = SceneIndex.of(m)
    np.testing.assert_allclose(m.body_ipos[ix.obj_body], want.body_ipos[ix.obj_body], atol=1e-12)
    a, n = m.body_dofadr[ix.obj_body], m.body_dofnum[ix.obj_body]
    np.testing.assert_array_equal(m.dof_simplenum[a:a + n], want.dof_simplenum[a:a + n])
    assert m.body_mass[ix.obj_body] == pytest.approx(1.2 * want.body_mass[ix.obj_body])
    with pytest.raises(ValueError, match="compiled as a simple body"):
        apply_overlay(build_model(SceneConfig(object="cylinder_train")), ov)
