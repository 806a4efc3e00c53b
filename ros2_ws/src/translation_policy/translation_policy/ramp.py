"""ROS-free pieces of policy_node: the start-up ramp and the packaged default checkpoint."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from tactile_iht import constants as C

DEFAULT_CHECKPOINT = "data/policies/s3_axis.pt"


def default_checkpoint_path() -> Path:
    """The trained S3-Axis policy shipped inside the tactile_iht package (may not exist yet)."""
    return Path(str(resources.files("tactile_iht").joinpath(DEFAULT_CHECKPOINT)))


class Ramp:
    """Linear joint-space move from q_start to q_goal (16,) rad over duration_s starting at t0 (s),
    then a hold of settle_s. Targets are clipped to the joint limits (as the driver would)."""

    def __init__(self, q_start: np.ndarray, q_goal: np.ndarray, t0: float, duration_s: float, settle_s: float = 0.0):
        self.q0 = np.clip(np.asarray(q_start, np.float64), C.JOINT_LOWER, C.JOINT_UPPER)
        self.q1 = np.clip(np.asarray(q_goal, np.float64), C.JOINT_LOWER, C.JOINT_UPPER)
        if self.q0.shape != (C.NUM_JOINTS,) or self.q1.shape != (C.NUM_JOINTS,):
            raise ValueError(f"ramp poses must have shape ({C.NUM_JOINTS},), got {self.q0.shape} and {self.q1.shape}")
        self.t0, self.duration, self.settle = float(t0), max(float(duration_s), 0.0), max(float(settle_s), 0.0)

    def fraction(self, t: float) -> float:
        """0 at t0, 1 at t0 + duration (and after)."""
        if self.duration <= 0:
            return 1.0
        return float(np.clip((t - self.t0) / self.duration, 0.0, 1.0))

    def at(self, t: float) -> np.ndarray:
        """Target (16,) rad at time t."""
        a = self.fraction(t)
        return self.q0 + (self.q1 - self.q0) * a

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.duration + self.settle
