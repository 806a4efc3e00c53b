"""World (sim_node's core): sample schedule, finite-differenced skin velocity, PD targets, reset,
bad configuration, and raw-mode agreement with the skin model through the real binarizer."""
import mujoco
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.sim.world import World, WorldConfig
from tactile_iht.tactile.binarizer import Binarizer


@pytest.fixture(scope="module")
def world():
    return World(WorldConfig(object="cylinder", tactile_noise=False))


def test_sample_schedule_matches_the_hardware_rates(world):
    world.reset()
    n = 900  # 3 s
    steps_t, steps_p = [], []
    for _ in range(n):
        tick = world.step()
        if tick.tactile is not None:
            steps_t.append(tick.step)
        if tick.pose is not None:
            steps_p.append(tick.step)
    assert world.time == pytest.approx(3.0)
    assert len(steps_t) == 234          # 3 s * 78 Hz
    assert len(steps_p) == 720          # 3 s * 240 Hz
    # samples lie on the 1/300 s grid: 300/78 = 3.85 -> gaps of 3 or 4 steps; 300/240 -> 1 or 2
    assert set(np.diff(steps_t)) == {3, 4}
    assert set(np.diff(steps_p)) == {1, 2}
    # each sample is due at the first step at or after k / rate
    k = np.arange(1, len(steps_t) + 1)
    assert np.all(np.asarray(steps_t) == np.ceil(k * 300 / 78 - 1e-9))


def test_shear_uses_velocity_differenced_over_the_sample_interval():
    w = World(WorldConfig(object="cylinder", initial_grasp="none", tactile_noise=False))
    ix, d = w.idx, w.data
    w.sense(0.0)  # previous sample: the resting pose
    h, dy = 1.0 / 78.0, 0.0004  # object moves 0.4 mm along world +y (= pad +x) in one sample interval
    d.qpos[ix.obj_qpos + 1] += dy
    mujoco.mj_forward(w.model, d)
    s = w.sense(h)
    touching = s.continuous[:, 2] > 0.05
    assert touching.sum() >= 4
    # paper: S_x = S_z * (v_x + w_x) with v the pad-frame velocity = dy / h, w = 0 (pure translation)
    np.testing.assert_allclose(s.continuous[touching, 0] / s.continuous[touching, 2], dy / h, rtol=1e-4)
    np.testing.assert_allclose(s.continuous[touching, 1], 0.0, atol=1e-6)
    assert np.all(s.signs[touching, 0] == 1) and np.all(s.signs[touching, 2] == 1)


def test_targets_are_clipped_rejected_when_non_finite_and_tracked_by_the_pd():
    w = World(WorldConfig(object="cylinder", initial_grasp="none"))
    q = C.HOME_POSE.copy()
    q[0] = 5.0  # beyond the index abduction limit
    w.set_target(q)
    assert w.target[0] == pytest.approx(C.JOINT_UPPER[0])
    with pytest.raises(ValueError, match="non-finite"):
        w.set_target(np.full(16, np.nan))
    assert w.target[0] == pytest.approx(C.JOINT_UPPER[0])  # unchanged
    goal = C.HOME_POSE.copy()
    goal[0] = 0.2  # index abduction, in free air
    w.set_target(goal)
    for _ in range(300):
        tick = w.step()
    assert tick.joints.q[0] == pytest.approx(0.2, abs=0.02)
    # the reported effort is the PD's torque kp (q* - q) - kd qdot within the 0.7 N*m clamp, as
    # applied during the step (from the state one 1/300 s step earlier: hence the tolerance)
    j = tick.joints
    np.testing.assert_allclose(j.tau, np.clip(3.0 * (w.target - j.q) - 0.1 * j.qd, -0.7, 0.7), atol=1e-4)


def test_reset_starts_a_new_episode_from_the_grasp():
    w = World(WorldConfig(object="cylinder", seed=3))
    q0 = w.joint_sample().q.copy()
    assert w.grasp is not None and "reskin_pad" in w.grasp.touching
    for _ in range(60):
        w.step()
    w.set_target(C.HOME_POSE)
    for _ in range(60):
        w.step()
    w.reset()
    assert w.time == 0.0 and w.episode == 1
    np.testing.assert_allclose(w.joint_sample().q, q0, atol=1e-9)


@pytest.mark.parametrize("kwargs,match", [
    ({"object": "teapot"}, "unknown object 'teapot'"),
    ({"tactile_mode": "magnetic"}, "tactile_mode"),
    ({"initial_grasp": "pinch"}, "initial_grasp"),
    ({"tilt_deg": 60.0}, "tilt_deg"),
    ({"n_points": 4}, "n_points"),
])
def test_bad_configuration_names_the_problem(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WorldConfig(**kwargs)


def _slide(world: World, v: float, t_rest: float, t_slide: float, t_total: float):
    """Kinematic stimulus: the object rests on the pad, slides along world +y at v m/s for
    t_slide s, rests again. Returns (t, skin-model signs, binarizer signs or None) per 78 Hz sample."""
    ix, d = world.idx, world.data
    p0 = d.qpos[ix.obj_qpos:ix.obj_qpos + 3].copy()
    b = Binarizer()
    out = []
    for k in range(int(t_total * C.RESKIN_HZ)):
        t = (k + 1) / C.RESKIN_HZ
        s = float(np.clip(t - t_rest, 0.0, t_slide)) * v
        d.qpos[ix.obj_qpos:ix.obj_qpos + 3] = p0 + np.array([0.0, s, -0.0005])
        mujoco.mj_forward(world.model, d)
        smp = world.sense(t)
        out.append((t, smp.clean_signs.copy(), b.update(smp.field)))
    return out


def test_raw_mode_field_binarizes_to_the_skin_model_signs():
    """Clean conditions (no field noise): after a slide starts, the binarizer (the code
    binarizer_node runs) reports the skin model's shear sign; the comparison window skips its
    0.15 s current-window lag and ends before its 0.8 s change memory decays."""
    w = World(WorldConfig(object="cylinder", tactile_mode="raw", field_noise=False, initial_grasp="none"))
    rows = _slide(w, v=0.03, t_rest=1.5, t_slide=1.0, t_total=3.0)
    rest = [(c, o) for t, c, o in rows if o is not None and t < 1.5]
    onset = [(c, o) for t, c, o in rows if o is not None and 1.5 + 0.2 <= t <= 1.5 + 0.6]
    assert rest and onset
    agree_rest = np.mean([np.mean(c[:, :2] == o[:, :2]) for c, o in rest])
    agree_x = np.mean([np.mean(c[:, 0] == o[:, 0]) for c, o in onset])
    assert agree_rest == 1.0     # at rest both say "no shear"
    assert agree_x >= 0.95       # during the slide both say +x (toward the ring finger)
    assert all(np.all(c[:, 0] == 1) for c, _ in onset)
