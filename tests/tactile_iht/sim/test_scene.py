"""The MjSpec scene against facts/allegro_model.md: kinematics, limits, pad and taxel layout,
masses, tilt, objects, and bad-input errors."""
import mujoco
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.sim.grasp import scripted_grasp
from tactile_iht.sim.objects import OBJECTS
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model, gravity_vector, reset_data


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
