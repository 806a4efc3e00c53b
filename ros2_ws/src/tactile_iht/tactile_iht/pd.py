"""The joint PD law, shared by the simulation (MuJoCo position actuators), the training
environments and the Allegro driver's 300 Hz loop, so the three cannot drift apart.

    tau = clip(kp * (q_target - q) - kd * qdot, -tau_max, tau_max)        [N*m]

Gains are in N*m/rad and N*m*s/rad. The simulation runs the law inside every physics step
(dt = 1/300 s) through MuJoCo ``position`` actuators whose gain, bias and force range are set by
:func:`actuator_params` from the same :class:`PDGains`. The real driver evaluates
:func:`pd_torque` in its own thread and converts N*m to the Allegro's normalised torque / PWM
(:func:`torque_to_pwm`: the normalised clamp, then the per-joint PWM table).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import constants as C


def _full(value: float) -> list[float]:
    return [float(value)] * C.NUM_JOINTS


@dataclass
class PDGains:
    """Per-joint PD gains and torque clamp, CAN order."""

    kp: list[float] = field(default_factory=lambda: _full(3.0))
    """Proportional gain, N*m/rad (the release's 3.0)."""
    kd: list[float] = field(default_factory=lambda: _full(0.1))
    """Derivative gain on joint velocity, N*m*s/rad (the release's 0.1)."""
    tau_max: list[float] = field(default_factory=lambda: _full(0.7))
    """Symmetric torque clamp, N*m (the release's 0.7)."""

    def __post_init__(self) -> None:
        for name in ("kp", "kd", "tau_max"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape == ():
                arr = np.full(C.NUM_JOINTS, float(arr))
            if arr.shape != (C.NUM_JOINTS,):
                raise ValueError(f"PDGains.{name} must have {C.NUM_JOINTS} values (CAN order), got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"PDGains.{name} must be finite, got {arr.tolist()}")
            if name != "kd" and np.any(arr <= 0):
                raise ValueError(f"PDGains.{name} must be > 0, got {arr.tolist()}")
            if name == "kd" and np.any(arr < 0):
                raise ValueError(f"PDGains.kd must be >= 0, got {arr.tolist()}")
            setattr(self, name, arr.tolist())

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(kp, kd, tau_max), each shape (16,) float64."""
        return (np.asarray(self.kp), np.asarray(self.kd), np.asarray(self.tau_max))


def pd_torque(q_target: np.ndarray, q: np.ndarray, qdot: np.ndarray, gains: PDGains) -> np.ndarray:
    """The PD law. All inputs shape (..., 16) in rad, rad/s; returns N*m, same shape."""
    kp, kd, tau_max = gains.arrays()
    tau = kp * (np.asarray(q_target) - np.asarray(q)) - kd * np.asarray(qdot)
    return np.clip(tau, -tau_max, tau_max)


def actuator_params(gains: PDGains) -> dict[str, np.ndarray]:
    """MuJoCo ``position`` actuator parameters that evaluate :func:`pd_torque` inside the step.

    MuJoCo's affine actuator force is gain*ctrl + b0 + b1*q + b2*qdot, clamped to forcerange, so
    gainprm[0] = kp, biasprm = (0, -kp, -kd), forcerange = +-tau_max. Shapes (16,), (16, 3), (16, 2).
    """
    kp, kd, tau_max = gains.arrays()
    return {
        "gainprm0": kp.copy(),
        "biasprm": np.stack([np.zeros_like(kp), -kp, -kd], axis=1),
        "forcerange": np.stack([-tau_max, tau_max], axis=1),
    }


def apply_to_model(model, gains: PDGains, actuator_ids: np.ndarray | None = None) -> None:
    """Write the PD gains into a compiled ``mujoco.MjModel``'s 16 hand actuators (CAN order)."""
    ids = np.arange(C.NUM_JOINTS) if actuator_ids is None else np.asarray(actuator_ids)
    p = actuator_params(gains)
    model.actuator_gainprm[ids, 0] = p["gainprm0"]
    model.actuator_biasprm[ids, :3] = p["biasprm"]
    model.actuator_forcerange[ids] = p["forcerange"]
    model.actuator_forcelimited[ids] = 1


def torque_to_pwm(tau_nm: np.ndarray, unit_torque_limit: float = 1.0,
                  nm_per_unit: float = C.NM_PER_UNIT_TORQUE,
                  pwm_per_unit: float = C.PWM_PER_UNIT_TORQUE_V4,
                  pwm_limit: np.ndarray = C.PWM_LIMIT) -> np.ndarray:
    """N*m -> int16 PWM for the Allegro V4 with two clamps: the normalised torque limit, then the
    per-joint PWM table. Shape (16,) -> (16,) int64. Non-finite input raises ValueError."""
    tau_nm = np.asarray(tau_nm, dtype=np.float64)
    if not np.all(np.isfinite(tau_nm)):
        raise ValueError(f"non-finite torque {tau_nm.tolist()}: refusing to convert to PWM")
    unit = np.clip(tau_nm / nm_per_unit, -unit_torque_limit, unit_torque_limit)
    pwm = np.clip(unit * pwm_per_unit, -pwm_limit, pwm_limit)
    return np.rint(pwm).astype(np.int64)


def pwm_to_torque(pwm: np.ndarray, nm_per_unit: float = C.NM_PER_UNIT_TORQUE,
                  pwm_per_unit: float = C.PWM_PER_UNIT_TORQUE_V4) -> np.ndarray:
    """int16 PWM -> N*m (the inverse scale, no clamp). Used by the device emulator."""
    return np.asarray(pwm, dtype=np.float64) / pwm_per_unit * nm_per_unit
