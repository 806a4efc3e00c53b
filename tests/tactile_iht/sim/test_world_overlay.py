"""WorldConfig.overlay (sim_node's `overlay` parameter): the world's model carries the overlay,
its joint samples are the overlay's sensor (delay, backlash) and its raw field goes through the
field effects; bad files fail at configuration."""
import numpy as np
import pytest
import yaml

from tactile_iht import constants as C
from tactile_iht.sim.objects import get_object
from tactile_iht.sim.world import World, WorldConfig

J2 = C.JOINT_NAMES[2]


def write(tmp_path, ov):
    p = tmp_path / "overlay.yaml"
    p.write_text(yaml.safe_dump(ov))
    return str(p)


def test_world_model_carries_the_overlay(tmp_path):
    ov = {"mismatch_overlay": 1, "engine": {"torque_scale": {J2: 0.8}, "frictionloss": {J2: 0.05},
                                            "command_delay_s": 0.02},
          "object": {"mass_scale": 1.5, "pad_friction": 0.4}}
    w = World(WorldConfig(object="cylinder", initial_grasp="none", tactile_noise=False, overlay=write(tmp_path, ov)))
    m, ix = w.model, w.idx
    assert m.dof_frictionloss[ix.dof_hand[2]] == 0.05
    assert m.dof_frictionloss[np.delete(ix.dof_hand, 2)].max() == 0.0
    assert m.actuator_gainprm[ix.act_hand[2], 0] == pytest.approx(2.4)       # 3.0 x 0.8
    np.testing.assert_allclose(m.actuator_forcerange[ix.act_hand[2]], [-0.56, 0.56])
    assert m.body_mass[ix.obj_body] == pytest.approx(1.5 * get_object("cylinder").mass)
    assert m.geom_friction[ix.pad_geom, 0] == 0.4
    np.testing.assert_allclose(m.actuator_delay[ix.act_hand], 0.02)
    for _ in range(30):
        tick = w.step()
    assert np.all(np.isfinite(tick.joints.q))


def test_plain_world_has_no_overlay():
    w = World(WorldConfig(object="cylinder", initial_grasp="none", tactile_noise=False))
    assert w.overlay is None and w.sensor is None
    assert w.model.dof_frictionloss.max() == 0.0 and w.model.actuator_delay.max() == 0.0


def test_world_joint_samples_are_delayed_and_backlashed(tmp_path):
    d = 0.01   # 3 physics steps
    ov = {"mismatch_overlay": 1, "sensor": {"joint_state_delay_s": d, "backlash_rad": {J2: 0.01}}}
    w = World(WorldConfig(object="cylinder", initial_grasp="none", tactile_noise=False, overlay=write(tmp_path, ov)))
    tgt = w.target
    tgt[[1, 2, 5]] += 0.4
    w.set_target(tgt)
    truth, pub = [w.joint_sample()], []
    for _ in range(20):
        tick = w.step()
        truth.append(w.joint_sample())
        pub.append(tick.joints)
    beta = np.zeros(16)
    beta[2] = 0.01
    for k in range(3, 20):   # the sample published at step k+1 is the true state of step k+1-3, backlashed
        src = truth[k + 1 - 3]
        np.testing.assert_allclose(pub[k].q, src.q - beta * np.tanh(src.tau / 0.002), atol=1e-12)
        np.testing.assert_allclose(pub[k].qd, src.qd, atol=1e-12)
        assert pub[k].t == pytest.approx(truth[k + 1].t)
    assert np.abs(pub[10].q - truth[11].q).max() > 1e-3


def test_world_raw_field_goes_through_the_field_effects(tmp_path):
    cfg = dict(object="cylinder", tactile_mode="raw", field_noise=False, initial_grasp="none")
    plain = World(WorldConfig(**cfg))
    sat = World(WorldConfig(**cfg, overlay=write(tmp_path, {"mismatch_overlay": 1, "sensor": {"saturation_t": 1e-5}})))
    fp, fs = [], []
    for _ in range(12):
        a, b = plain.step(), sat.step()
        if a.tactile is not None:
            fp.append(a.tactile.field)
            fs.append(b.tactile.field)
    fp, fs = np.array(fp), np.array(fs)
    assert np.abs(fp).max() > 1e-5                       # the clip is exercised
    np.testing.assert_allclose(fs, np.clip(fp, -1e-5, 1e-5), rtol=0, atol=1e-12)


def test_bad_overlay_path_fails_at_configuration(tmp_path):
    with pytest.raises(ValueError, match=r"overlay file '.*nope.yaml' does not exist"):
        WorldConfig(overlay=str(tmp_path / "nope.yaml"))


def test_a_command_delay_acts_on_the_episode_not_on_the_grasp(tmp_path):
    """The scripted grasp is the set-up of a hand at rest: with a 30 ms command delay the world
    starts in exactly the undelayed world's state (it settled 2.3 mrad away when the grasp itself
    ran delayed); the episode's commands then arrive 9 physics steps (30 ms) late."""
    ov = {"mismatch_overlay": 1, "engine": {"command_delay_s": 0.03}}
    plain = World(WorldConfig(object="cylinder", tactile_noise=False))
    held = World(WorldConfig(object="cylinder", tactile_noise=False))
    late = World(WorldConfig(object="cylinder", tactile_noise=False, overlay=write(tmp_path, ov)))
    assert np.array_equal(late.data.qpos, plain.data.qpos) and np.array_equal(late.data.qvel, plain.data.qvel)
    tgt = plain.target
    tgt[[1, 5, 9]] += 0.2
    plain.set_target(tgt)
    late.set_target(tgt)
    same, moved = [], []
    for k in range(20):
        plain.step(), held.step(), late.step()
        (same if k < 9 else moved).append(np.abs(late.data.qpos - held.data.qpos).max())
    assert max(same) == 0.0, same                       # the command has not arrived: the held world
    assert min(moved[1:]) > 0 and np.abs(late.data.qpos - plain.data.qpos).max() > 0, moved   # then it acts, late
