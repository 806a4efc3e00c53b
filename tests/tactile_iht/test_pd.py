"""The one PD law: hand-computed values, the two PWM clamps, and that MuJoCo's position actuators
evaluate exactly the same law inside the physics step."""
import mujoco
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.pd import PDGains, pd_torque, pwm_to_torque, torque_to_pwm
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model, reset_data


def test_pd_torque_hand_computed():
    g = PDGains()
    q_t = np.zeros(16); q = np.zeros(16); qd = np.zeros(16)
    q_t[1], q[1], qd[1] = 0.2, 0.1, 0.5          # 3*0.1 - 0.1*0.5 = 0.25
    q_t[2] = 1.0                                  # 3*1.0 = 3.0 -> clamped to 0.7
    q[3], qd[3] = 0.1, -1.0                       # 3*(-0.1) + 0.1 = -0.2
    tau = pd_torque(q_t, q, qd, g)
    assert tau[1] == pytest.approx(0.25)
    assert tau[2] == pytest.approx(0.7)
    assert tau[3] == pytest.approx(-0.2)
    assert tau[0] == 0.0


def test_gains_validation_names_the_field():
    with pytest.raises(ValueError, match="kp"):
        PDGains(kp=[1.0] * 15)
    with pytest.raises(ValueError, match="tau_max"):
        PDGains(tau_max=[-1.0] * 16)
    with pytest.raises(ValueError, match="kd"):
        PDGains(kd=[float("nan")] * 16)


def test_torque_to_pwm_two_clamps():
    # 0.35 N*m = 0.5 normalised = 600 PWM; joint 1 (675 limit) passes, joint 0 (375) clamps.
    tau = np.full(16, 0.35)
    pwm = torque_to_pwm(tau)
    assert pwm[1] == 600
    assert pwm[0] == 375
    # the normalised clamp acts first: 0.7 N*m = 1.0 -> limit 0.4 -> 480 PWM on joint 1
    assert torque_to_pwm(np.full(16, 0.7), unit_torque_limit=0.4)[1] == 480
    assert pwm_to_torque(np.array([600]))[0] == pytest.approx(0.35)
    with pytest.raises(ValueError, match="non-finite"):
        torque_to_pwm(np.full(16, np.nan))


def test_mujoco_actuators_evaluate_the_same_law():
    gains = PDGains(kp=list(np.linspace(2.0, 4.0, 16)), kd=[0.12] * 16, tau_max=[0.5] * 16)
    model = build_model(SceneConfig(object="none", gains=gains))
    data = mujoco.MjData(model)
    idx = SceneIndex.of(model)
    rng = np.random.default_rng(1)
    q = np.clip(C.HOME_POSE + rng.uniform(-0.2, 0.2, 16), C.JOINT_LOWER, C.JOINT_UPPER)
    reset_data(model, data, q)
    data.qvel[idx.dof_hand] = rng.uniform(-1, 1, 16)
    target = np.clip(q + rng.uniform(-0.3, 0.3, 16), C.JOINT_LOWER, C.JOINT_UPPER)
    data.ctrl[idx.act_hand] = target
    mujoco.mj_forward(model, data)
    expected = pd_torque(target, data.qpos[idx.qpos_hand], data.qvel[idx.dof_hand], gains)
    np.testing.assert_allclose(data.actuator_force[idx.act_hand], expected, atol=1e-9)
