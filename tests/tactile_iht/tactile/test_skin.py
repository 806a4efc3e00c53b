"""The skin model against the paper's formulas and hand-computed values."""
import mujoco
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.sim.scene import SceneConfig, build_model
from tactile_iht.tactile.pointcloud import sample_object_cloud, sample_primitives
from tactile_iht.tactile.skin import (MODALITIES, SkinConfig, SkinModel, add_flip_noise, apply_modality,
                                      threshold)

I3 = np.eye(3)[None]
Z3 = np.zeros((1, 3))


def _pad_frame_call(model, pos=(0, 0, 0), v=(0, 0, 0), w=(0, 0, 0), continuous=True):
    """Pad at the world origin with identity rotation, object at `pos` with identity rotation."""
    args = (np.array([pos], float), I3, Z3, I3, np.array([v], float), np.array([w], float))
    return model.continuous(*args) if continuous else model.observe(*args)


def test_single_point_penetration_hand_computed():
    # One point 10 mm above taxel 4; no threshold noise: P = 0.0275 - 0.010 = 0.0175 m.
    k = 4
    pts = np.zeros((1, 1, 3), np.float32)
    area = 0.02  # m^2 -> D = 1 / 0.02 / 1e5 = 5e-4
    skin = SkinModel(pts, area, SkinConfig(threshold_noise=0.0))
    pos = C.TAXEL_POS_PAD[k] + np.array([0, 0, 0.010])
    s = _pad_frame_call(skin, pos=pos)
    assert s[0, k, 2] == pytest.approx(0.0175 / 5e-4, rel=1e-5)
    # every other taxel is at least 1 cm away in the plane: hand-check one of them
    d = np.linalg.norm(C.TAXEL_POS_PAD - pos, axis=1)
    expected = np.maximum(0.0275 - d, 0) / 5e-4
    np.testing.assert_allclose(s[0, :, 2], expected, rtol=1e-4, atol=1e-6)


def test_no_contact_gives_zeros():
    pc = sample_primitives([(mujoco.mjtGeom.mjGEOM_SPHERE, (0.03, 0, 0), (0, 0, 0), (1, 0, 0, 0))], 500)
    skin = SkinModel(pc.points[None], pc.area)
    s = _pad_frame_call(skin, pos=(0, 0, 0.2), v=(0.1, 0.1, 0))
    assert np.all(s == 0)
    args = (np.array([[0, 0, 0.2]]), I3, Z3, I3, np.array([[0.1, 0.1, 0]]), Z3)
    assert np.all(skin.observe(*args, noise=False) == 0)


def test_sliding_object_gives_sign_of_v_plus_w_on_active_taxels():
    m = build_model(SceneConfig(object="cylinder_train"))
    pc = sample_object_cloud(m, 500)
    skin = SkinModel(pc.points[None], pc.area, SkinConfig(flip_prob=0.0))
    # cylinder axis along pad x, resting on the pad: centre at radius above the top surface
    rot = np.array([[[0, 0, 1], [0, 1, 0], [-1, 0, 0]]], float)  # local z -> pad x
    for v, w in [((0.05, 0, 0), (0, 0, 0)), ((-0.02, 0.03, 0), (0.0, -0.05, 0)), ((0.01, 0, 0), (-0.04, 0, 0))]:
        args = (np.array([[0, 0, 0.02944]]), rot, Z3, I3, np.array([v]), np.array([w]))
        s = skin.observe(*args)
        active = skin.continuous(*args)[0, :, 2] > C.TACTILE_EPS
        assert active.sum() >= 8
        vw = np.array(v) + np.array(w)
        assert np.all(s[0, active, 0] == np.sign(vw[0]))
        assert np.all(s[0, active, 1] == np.sign(vw[1]))
        assert np.all(s[0, active, 2] == 1)


def test_scaling_a_flat_object_leaves_normal_signal_unchanged():
    # A plate lying on the pad, bottom face 5 mm above the surface; doubling its size with the same
    # point count quarters the density, so sum(P)/D is unchanged up to sampling error.
    sz = []
    for scale in (1.0, 2.0):
        half = (0.08 * scale, 0.06 * scale, 0.004 * scale)
        pc = sample_primitives([(mujoco.mjtGeom.mjGEOM_BOX, half, (0, 0, 0), (1, 0, 0, 0))], 6000, seed=3)
        skin = SkinModel(pc.points[None], pc.area, SkinConfig(threshold_noise=0.0))
        sz.append(_pad_frame_call(skin, pos=(0, 0, 0.005 + half[2]))[0, :, 2])
    assert sz[0].mean() > 0.1
    np.testing.assert_allclose(sz[1].mean(), sz[0].mean(), rtol=0.1)


def test_threshold_eps():
    s = np.zeros((16, 3), np.float32)
    s[0] = (0.02, -0.02, 0.5)
    s[1] = (0.005, -0.009, 0.009)
    out = threshold(s)
    assert out[0].tolist() == [1, -1, 1]
    assert out[1].tolist() == [0, 0, 0]


@pytest.mark.parametrize("modality", MODALITIES)
def test_modality_masks(modality):
    signs = np.tile(np.array([[-1.0, 1.0, 1.0]], np.float32), (16, 1))
    out = apply_modality(signs, modality)
    expected = {"s3_axis": [-1, 1, 1], "u3_axis": [1, 1, 1], "signed_shear": [-1, 1, 0],
                "normal_only": [0, 0, 1], "proprio_only": [0, 0, 0]}[modality]
    assert np.all(out == np.array(expected, np.float32))
    noisy = add_flip_noise(out[None].repeat(200, 0), modality, 0.5, np.random.default_rng(0))
    if modality == "signed_shear":
        assert np.all(noisy[..., 2] == 0)
    if modality == "normal_only":
        assert np.all(noisy[..., :2] == 0)
    if modality == "u3_axis":
        assert noisy[..., :2].min() >= 0
    if modality == "proprio_only":
        assert np.all(noisy == 0)


def test_flip_noise_rate_within_binomial_error():
    rng = np.random.default_rng(7)
    n = 20000
    signs = np.zeros((n, 16, 3), np.float32)
    out = add_flip_noise(signs, "s3_axis", 0.03, rng)
    # a replaced shear element changes with probability 2/3 ({-1,1} of {-1,0,1}); z with 1/2
    for axis, p_change in ((0, 0.03 * 2 / 3), (1, 0.03 * 2 / 3), (2, 0.03 * 0.5)):
        k = np.count_nonzero(out[..., axis] != 0)
        m = n * 16
        sigma = np.sqrt(m * p_change * (1 - p_change))
        assert abs(k - m * p_change) < 4 * sigma, (axis, k / m)


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown tactile modality 'tactile'"):
        SkinConfig(modality="tactile")
    with pytest.raises(ValueError, match="shape"):
        SkinModel(np.zeros((10, 3)), 1.0)
    m = build_model(SceneConfig(object="none"))
    with pytest.raises(ValueError, match="no body named 'object'"):
        sample_object_cloud(m, 100)


def test_point_cloud_area_and_uniformity():
    m = build_model(SceneConfig(object="cylinder_train", scale=1.0))
    pc = sample_object_cloud(m, 1000)
    r, h = 0.02944, 0.27
    assert pc.area == pytest.approx(2 * np.pi * r * h + 2 * np.pi * r * r, rel=1e-6)
    radial = np.linalg.norm(pc.points[:, :2], axis=1)
    on_side = np.abs(np.abs(pc.points[:, 2]) - h / 2) > 1e-6
    np.testing.assert_allclose(radial[on_side], r, rtol=1e-5)
    assert on_side.mean() == pytest.approx(2 * np.pi * r * h / pc.area, abs=0.01)
