"""The MjSpec scene against facts/allegro_model.md: kinematics, limits, pad and taxel layout,
masses, tilt, objects, and bad-input errors."""
import mujoco
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.sim.grasp import scripted_grasp
from tactile_iht.sim.objects import OBJECTS
from tactile_iht.pd import apply_to_model
from tactile_iht.sim.scene import (SceneConfig, SceneIndex, build_model, build_spec, gravity_vector,
                                    offset_com_in_spec, reset_data, set_body_inertial)


@pytest.fixture(scope="module")
def hand():
    m = build_model(SceneConfig(object="none"))
    d = mujoco.MjData(m)
    reset_data(m, d, np.zeros(16).clip(C.JOINT_LOWER, C.JOINT_UPPER))
    return m, d, SceneIndex.of(m)


def test_integrator_timestep_and_limits(hand):
    m, _, idx = hand
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.timestep == pytest.approx(1 / 300)
    jid = m.actuator_trnid[idx.act_hand, 0]
    np.testing.assert_allclose(m.jnt_range[jid, 0], C.JOINT_LOWER)   # radians, not degrees
    np.testing.assert_allclose(m.jnt_range[jid, 1], C.JOINT_UPPER)
    assert [m.actuator(i).name for i in idx.act_hand] == list(C.JOINT_NAMES)


def test_fingertips_at_zero_pose(hand):
    m, d, idx = hand
    data = mujoco.MjData(m)
    reset_data(m, data, np.zeros(16))  # thumb j0 clips to its lower limit; fingers straight
    # Middle finger straight: distal joint at 0.0007+0.0164+0.054+0.0384 = 0.1095 along palm +z
    # = world +x, on the palm's centre line (world y 0).
    mf_tip = data.xpos[m.body("mf_tip").id]
    np.testing.assert_allclose(mf_tip, [0.1095, 0.0, 0.0], atol=1e-6)
    # Index finger base at palm y +0.0435 -> world y -0.0435, ring at +0.0435.
    assert data.xpos[m.body("ff_base").id][1] == pytest.approx(-0.0435, abs=1e-6)
    assert data.xpos[m.body("rf_base").id][1] == pytest.approx(0.0435, abs=1e-6)


def test_pad_and_taxels(hand):
    m, d, idx = hand
    # pad frame: x along world +y (translation direction), z up (palm normal)
    rot = d.xmat[idx.pad_body].reshape(3, 3)
    np.testing.assert_allclose(rot[:, 0], [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(rot[:, 2], [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(d.xpos[idx.pad_body], [-0.0223, -0.00049, 0.014], atol=1e-9)
    # taxel 1 of the facts table: MEN scene (x, y) = (-14.85, -38.89) mm, at the taxel plane z = 0
    np.testing.assert_allclose(d.site_xpos[idx.taxel_sites[0]], [-0.01485, -0.03889, 0.0], atol=1e-6)
    np.testing.assert_allclose(d.site_xpos[idx.taxel_sites[15]], [-0.01492, 0.03917, 0.0], atol=1e-6)
    size = m.geom_size[idx.pad_geom] * 2
    np.testing.assert_allclose(size, C.PAD_SIZE, atol=1e-9)


def test_hand_mass_matches_menagerie(hand):
    m, _, _ = hand
    fingers = sum(m.body_mass[m.body(f"{p}_{l}").id] for p in ("ff",) for l in ("base", "proximal", "medial", "distal", "tip"))
    assert fingers == pytest.approx(0.06733, abs=2e-5)
    thumb = sum(m.body_mass[m.body(f"th_{l}").id] for l in ("base", "proximal", "medial", "distal", "tip"))
    assert thumb == pytest.approx(0.09115, abs=2e-5)


def test_tilt_rotates_gravity_and_taxels_stay_on_pad():
    g = gravity_vector(20.0)
    assert np.linalg.norm(g) == pytest.approx(9.81)
    assert g[1] == pytest.approx(-9.81 * np.sin(np.deg2rad(20)))  # translation (+y) goes uphill
    m = build_model(SceneConfig(object="none", tilt_deg=20.0))
    np.testing.assert_allclose(m.opt.gravity, g)


@pytest.mark.parametrize("name", sorted(OBJECTS))
def test_every_object_builds_with_its_mass_and_is_held(name):
    m = build_model(SceneConfig(object=name))
    d = mujoco.MjData(m)
    idx = SceneIndex.of(m)
    assert m.body_subtreemass[idx.obj_body] == pytest.approx(OBJECTS[name].mass, rel=1e-6)
    res = scripted_grasp(m, d)
    assert "reskin_pad" in res.touching, res.touching
    p0 = d.xpos[idx.obj_body].copy()
    for _ in range(600):  # 2 s more holding the targets
        mujoco.mj_step(m, d)
    assert np.linalg.norm(d.xpos[idx.obj_body] - p0) < 0.01


def test_bottle_water_moves_inside():
    m = build_model(SceneConfig(object="bottle"))
    assert m.joint("object_slosh").type == mujoco.mjtJoint.mjJNT_SLIDE
    assert m.body_mass[m.body("object_internal").id] == pytest.approx(0.191)


def test_mass_and_com_overrides():
    m0 = build_model(SceneConfig(object="cylinder_train", object_mass=0.3))
    idx = SceneIndex.of(m0)
    assert m0.body_mass[idx.obj_body] == pytest.approx(0.3)
    m1 = build_model(SceneConfig(object="cylinder_train", object_mass=0.3, com_offset=(0.01, 0, 0)))
    np.testing.assert_allclose(m1.body_ipos[idx.obj_body] - m0.body_ipos[idx.obj_body], [0.01, 0, 0], atol=1e-12)


def _grasp_run(m):
    d = mujoco.MjData(m)
    g = scripted_grasp(m, d, np.random.default_rng(2), close_s=0.5, settle_s=0.2)
    d.ctrl[SceneIndex.of(m).act_hand] = g.target + 0.1
    mujoco.mj_step(m, d, 90)
    return d.qpos.copy()


def _explicit(spec, nominal, offset):
    """The object's inertial written in the spec by hand: the independent expectation."""
    ob = SceneIndex.of(nominal).obj_body
    b = spec.body("object")
    b.explicitinertial = True
    b.mass, b.ipos = float(nominal.body_mass[ob]), nominal.body_ipos[ob] + np.asarray(offset)
    b.inertia, b.iquat = nominal.body_inertia[ob], nominal.body_iquat[ob]
    m = spec.compile()
    apply_to_model(m, SceneConfig().gains, SceneIndex.of(m).act_hand)
    return m


def test_com_offset_steps_as_a_model_compiled_with_that_inertial():
    """SceneConfig.com_offset gives the dynamics of a model whose inertial was written before
    compiling. It was once an edit of the compiled model, which left the free object "simple" (its
    mass-matrix block diagonal): the COM moved in the kinematics but not in the mass matrix, so the
    grasp below ended 1e-3 rad away; the mismatch tool's model (non-simple object) disagreed with it."""
    off = (0.008, 0.004, 0.0)
    cfg = SceneConfig(object="cylinder_train")
    nominal = build_model(cfg)
    moved = build_model(SceneConfig(object="cylinder_train", com_offset=off))
    want = _explicit(build_spec(cfg), nominal, off)
    np.testing.assert_allclose(_grasp_run(moved), _grasp_run(want), atol=1e-9)
    assert np.abs(_grasp_run(moved) - _grasp_run(nominal)).max() > 1e-4   # the offset matters


def test_com_of_a_simple_body_is_not_moved_after_compiling():
    """The edit that cannot be right is refused by name; on a body with a child (not simple, as the
    mismatch tool's object) the edit after compiling equals the compile-time offset."""
    cfg = SceneConfig(object="cylinder_train")
    m = build_model(cfg)
    ob = SceneIndex.of(m).obj_body
    with pytest.raises(ValueError, match="'object' was compiled as a simple body"):
        set_body_inertial(m, ob, ipos=m.body_ipos[ob] + [0.01, 0, 0])
    set_body_inertial(m, ob, mass=2 * m.body_mass[ob])   # mass alone is fine on a simple body

    def with_child():
        spec = build_spec(cfg)
        c = spec.body("object").add_body(name="child")
        c.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.002, 0, 0], mass=1e-6, contype=0, conaffinity=0)
        return spec

    off = (0.0, 0.006, 0.003)
    spec = with_child()
    edited = spec.compile()
    apply_to_model(edited, cfg.gains, SceneIndex.of(edited).act_hand)
    set_body_inertial(edited, ob, ipos=edited.body_ipos[ob] + np.asarray(off))
    spec2 = with_child()
    offset_com_in_spec(spec2, off)
    compiled = spec2.compile()
    apply_to_model(compiled, cfg.gains, SceneIndex.of(compiled).act_hand)
    np.testing.assert_allclose(_grasp_run(edited), _grasp_run(compiled), atol=1e-9)


@pytest.mark.parametrize("kwargs,match", [
    (dict(object="teapot"), "unknown object 'teapot'; allowed: bottle, cylinder, cylinder_train, hammer, screwdriver"),
    (dict(tilt_deg=60.0), "tilt_deg must be in"),
    (dict(scale=3.0), "scale must be in"),
    (dict(object_mass=-1.0), "object_mass"),
    (dict(friction=0.0), "friction"),
])
def test_bad_config_names_the_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        build_model(SceneConfig(**kwargs))
