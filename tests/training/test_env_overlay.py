"""EnvConfig.overlay: every env's model carries the mismatch overlay on top of its randomisation
(values against hand-computed expectations), the reset's PD draw composes with the torque scale,
the joint sensor effects act on the observed angles, overlay=None changes nothing, and bad files
fail with the path and the problem."""
import mujoco
import numpy as np
import pytest
import yaml

from tactile_iht import constants as C
from tactile_iht.envs.config import EnvConfig, RandomizationConfig
from tactile_iht.envs.iht_env import IHTEnv, cylinders_to_capsules
from tactile_iht.sim.objects import get_object
from tactile_iht.sim.scene import SceneConfig, build_model

J2 = C.JOINT_NAMES[2]
OV = {"mismatch_overlay": 1, "engine": {"torque_scale": {J2: 0.8}, "frictionloss": {J2: 0.05}},
      "object": {"mass_scale": 1.5, "pad_friction": 0.4}, "sensor": {}}
# what the overlay may change in a model; everything else must stay as the plain env built it
TOUCHED = {"dof_frictionloss", "actuator_gainprm", "actuator_biasprm", "actuator_forcerange", "body_mass",
           "body_inertia", "geom_friction", "geom_priority",
           # what MuJoCo derives from masses and geometry, recomputed by mj_setConst after the mass edit
           "body_invweight0", "dof_invweight0", "dof_M0", "body_subtreemass", "body_sameframe", "bvh_aabb",
           "dof_length"}


def write(tmp_path, ov, name="overlay.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(ov))
    return str(p)


def model_arrays(m) -> dict:
    return {k: np.array(getattr(m, k)) for k in dir(m)
            if not k.startswith("_") and isinstance(getattr(m, k), np.ndarray)}


def test_overlay_none_builds_exactly_the_plain_models():
    env = IHTEnv(EnvConfig(num_envs=2, tactile=False, seed=3))
    assert env.cfg.overlay is None and env.overlay is None
    for i, m in enumerate(env.sim.models):
        ref = build_model(SceneConfig(object="cylinder_train", scale=float(env.scale[i, 0]),
                                      length_scale=float(env.scale[i, 1]), object_mass=float(env.mass[i]),
                                      com_offset=tuple(env.com[i]), friction=float(env.friction[i])))
        cylinders_to_capsules(ref)
        a, b = model_arrays(m), model_arrays(ref)
        for k in a:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    env.close()


def test_an_empty_overlay_leaves_draws_and_trajectories_bit_identical(tmp_path):
    empty = write(tmp_path, {"mismatch_overlay": 1, "engine": {}, "object": {}, "sensor": {}})
    outs = []
    for ov in (None, empty):
        env = IHTEnv(EnvConfig(num_envs=2, tactile=False, seed=5, overlay=ov))
        obs, _ = env.reset(seed=5)
        rng = np.random.default_rng(1)
        seq = [obs["obs"]]
        for _ in range(3):
            obs, r, *_ = env.step(rng.uniform(-1, 1, (2, 16)))
            seq += [obs["obs"], obs["priv"], r]
        outs.append(seq)
        env.close()
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)


def test_every_env_model_carries_the_overlay_and_reset_gains_compose(tmp_path):
    n, seed = 3, 7
    rnd = RandomizationConfig(kp_range=(2.5, 2.5), kd_range=(0.08, 0.08))
    plain = IHTEnv(EnvConfig(num_envs=n, tactile=False, seed=seed, randomization=rnd))
    env = IHTEnv(EnvConfig(num_envs=n, tactile=False, seed=seed, randomization=rnd, overlay=write(tmp_path, OV)))
    # the masses the env draws at creation (scale jitter first, then mass), by hand
    rng = np.random.default_rng(seed)
    rng.uniform(-rnd.scale_jitter, rnd.scale_jitter, (n, 2))
    drawn = rng.uniform(*rnd.mass_range, n)
    ix = env.sim.idx
    a2, d2 = ix.act_hand[2], ix.dof_hand[2]
    for i, (m, p) in enumerate(zip(env.sim.models, plain.sim.models)):
        fl = np.zeros(16)
        fl[2] = 0.05
        np.testing.assert_array_equal(m.dof_frictionloss[ix.dof_hand], fl)
        assert m.dof_frictionloss[d2] == 0.05
        assert m.body_mass[ix.obj_body] == pytest.approx(1.5 * drawn[i], rel=1e-12)
        assert m.geom_friction[ix.pad_geom, 0] == 0.4 and m.geom_priority[ix.pad_geom] == 1
        # before any reset: the release's PD (3, 0.1, 0.7) scaled by 0.8 on joint 2
        assert m.actuator_gainprm[a2, 0] == pytest.approx(2.4)
        np.testing.assert_allclose(m.actuator_forcerange[a2], [-0.56, 0.56])
        a, b = model_arrays(m), model_arrays(p)
        changed = {k for k in a if not np.array_equal(a[k], b[k])}
        assert changed <= TOUCHED, changed - TOUCHED
    np.testing.assert_allclose(env.mass, 1.5 * drawn)
    env.reset(seed=1)
    obs, *_ = env.step(np.zeros((n, 16)))
    for m in env.sim.models:
        # the reset drew kp 2.5, kd 0.08 for every joint; the overlay's 0.8 on joint 2 survives it
        kp = np.full(16, 2.5)
        kd = np.full(16, 0.08)
        tmax = np.full(16, 0.7)
        kp[2], kd[2], tmax[2] = 2.0, 0.064, 0.56
        np.testing.assert_allclose(m.actuator_gainprm[ix.act_hand, 0], kp)
        np.testing.assert_allclose(m.actuator_biasprm[ix.act_hand, 1:3], np.stack([-kp, -kd], 1))
        np.testing.assert_allclose(m.actuator_forcerange[ix.act_hand], np.stack([-tmax, tmax], 1))
    np.testing.assert_allclose(obs["priv"][:, 5], 1.5 * drawn)   # privileged mass = the simulated one
    plain.close()
    env.close()


def test_joint_state_delay_and_backlash_act_on_the_observed_angles(tmp_path):
    ov = {"mismatch_overlay": 1, "sensor": {"joint_state_delay_s": 0.025, "backlash_rad": {J2: 0.01}}}
    env = IHTEnv(EnvConfig(num_envs=2, tactile=False, seed=2, randomization=RandomizationConfig(enabled=False),
                           overlay=write(tmp_path, ov)))
    beta = np.zeros(16)
    beta[2] = 0.01

    def sensed():   # what the encoder reads now, by hand
        return env.sim.q - beta * np.tanh(env.sim.tau / 0.002)

    env.reset(seed=2)
    prev = sensed()
    np.testing.assert_allclose(env.q_obs, prev)   # no history yet: the start pose
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(rng.uniform(-1, 1, (2, 16)))
        now = sensed()
        # 25 ms = half a control period: the midpoint of the last two control-step readings
        np.testing.assert_allclose(env.q_obs, 0.5 * (now + prev), atol=1e-12)
        assert np.abs(env.q_obs - env.sim.q).max() > 1e-4
        prev = now
    env.close()


def test_field_effects_are_named_as_not_modelled_by_the_env(tmp_path):
    p = write(tmp_path, {"mismatch_overlay": 1, "sensor": {"taxel_crosstalk": 0.2}})
    with pytest.warns(UserWarning, match=r"\['taxel_crosstalk'\].*sim_node applies them"):
        IHTEnv(EnvConfig(num_envs=1, tactile=False, overlay=p)).close()


@pytest.mark.parametrize("content,msg", [(None, "does not exist"), ({"engine": {}}, "not a mismatch overlay"),
                                         ({"mismatch_overlay": 1, "object": {"mass_scal": 2}},
                                          "unknown key(s) ['mass_scal'] in section 'object'")])
def test_bad_overlay_is_a_clear_value_error(tmp_path, content, msg):
    p = str(tmp_path / "nope.yaml") if content is None else write(tmp_path, content)
    with pytest.raises(ValueError) as e:
        EnvConfig(overlay=p).validate()
    assert msg in str(e.value) and p in str(e.value)
    with pytest.raises(ValueError, match="overlay file"):
        IHTEnv(EnvConfig(num_envs=1, tactile=False, overlay=p))
