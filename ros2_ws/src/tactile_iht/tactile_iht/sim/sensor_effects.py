"""Sensor effects the simulator can add to its streams (a mismatch overlay's sensor section), as
formulas shared by the simulator (overlay.SensorStream) and the mismatch tool's models."""
from __future__ import annotations

import numpy as np

from .. import constants as C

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
