"""Sensor effects the simulator can add to its streams (a mismatch overlay's sensor section), as
formulas shared by the simulator (overlay.SensorStream) and the mismatch tool's models."""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .. import constants as C
from ..transforms import quat_mul

TAU0 = 0.002    # N*m: smoothing of the backlash side switch
SIGMA_XT = 0.012  # m: the tool's cross-talk kernel width


def crosstalk_kernel() -> np.ndarray:
    d = np.linalg.norm(C.TAXEL_POS_PAD[:, None, :2] - C.TAXEL_POS_PAD[None, :, :2], axis=-1)
    k = np.exp(-0.5 * (d / SIGMA_XT) ** 2)
    np.fill_diagonal(k, 0.0)
    return k / k.sum(1, keepdims=True)


def backlash_offset(beta, tau, tau0: float = TAU0):
    """Encoder reading minus link angle for a play of beta rad: the link rests on the side of the
    gap the transmitted torque tau (N*m) pushes it to, the switch smoothed over tau0 N*m (the gap
    is crossed while the load changes sign, not at once)."""
    return beta * np.tanh(np.asarray(tau) / tau0)


@dataclass
class MocapNoise:
    """White noise of a motion-capture system on the object pose (marker-based systems report
    sub-millimetre position and sub-degree orientation noise on a rigid body of a few markers)."""

    pos_std_m: float = 1e-4
    """Per-axis position noise, m (the mismatch tool assumes it where a recording cannot tell)."""
    rot_std_rad: float = 2e-3
    """Per-axis rotation noise (a small rotation vector), rad."""

    def __post_init__(self) -> None:
        for name in ("pos_std_m", "rot_std_rad"):
            v = float(getattr(self, name))
            if not (0.0 <= v <= 0.1) or not np.isfinite(v):
                raise ValueError(f"{name} must be in [0, 0.1], got {v}")

    def apply(self, pose, rng: np.random.Generator):
        """A sim.world.PoseSample with this noise on its position and orientation."""
        pos = pose.pos + self.pos_std_m * rng.standard_normal(3)
        rv = self.rot_std_rad * rng.standard_normal(3)
        ang = float(np.linalg.norm(rv))
        dq = np.array([1.0, 0, 0, 0]) if ang < 1e-12 else np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * rv / ang])
        q = quat_mul(dq, pose.quat)
        return replace(pose, pos=pos, quat=q / np.linalg.norm(q))
