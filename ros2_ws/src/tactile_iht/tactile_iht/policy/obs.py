"""The one observation builder: used by the batched training env (N envs) and by the policy
node (N = 1), so the two cannot drift apart.

Inputs per step (CAN order, SI): q (N, 16) measured joint angles, rad; target (N, 16) the joint
targets the hand is holding, rad; tactile (N, 16, 3) taxel signs (any modality; the builder applies
the policy's modality mask itself, so a deployment can feed the full S3-Axis reading); goal (N, 3)
object goal minus the object's start in the reskin_pad frame, m.

Outputs (policy order, raw = not normalized; see spec.py for the layout):
actor_obs (N, 99), proprio_history (N, L + H, 32), tactile_history (N, L + H, 48) with
L = spec.long_history rows every spec.long_stride steps, then the last H = spec.history rows.

Where this differs from the release's deployment (facts 5.2), on purpose: the histories start
filled with the *current* reading (the deploy filled the tactile window with ones, i.e. "+shear,
+shear, contact" on every taxel), and the goal keeps its axes (the deploy swapped y and z).
"""
from __future__ import annotations

import numpy as np

from .. import constants as C
from ..tactile.skin import apply_modality
from .spec import GOAL_DIM, PROPRIO_DIM, TACTILE_DIM, PolicySpec


def _check(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=np.float32)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


class ObservationBuilder:
    """History buffers for n envs. Call `reset` for (re)started envs, `push` once per control step."""

    def __init__(self, spec: PolicySpec, n: int = 1):
        if n < 1:
            raise ValueError(f"n (number of envs) must be >= 1, got {n}")
        self.spec, self.n = spec, int(n)
        self.perm = np.asarray(spec.policy_from_can, dtype=np.int64)
        h = spec.buffer_len
        self.proprio = np.zeros((n, h, PROPRIO_DIM), np.float32)   # policy order [q, tgt], every step
        self.tactile = np.zeros((n, h, TACTILE_DIM), np.float32)
        L, S = int(spec.long_history), int(spec.long_stride)
        self._rows_out = np.concatenate([h - 1 - S * np.arange(L - 1, -1, -1), np.arange(h - spec.history, h)]).astype(np.int64)
        self.goal = np.tile(np.asarray(spec.goal, np.float32), (n, 1))

    def _ids(self, env_ids) -> np.ndarray:
        ids = np.arange(self.n) if env_ids is None else np.asarray(env_ids, dtype=np.int64).reshape(-1)
        if ids.size and (ids.min() < 0 or ids.max() >= self.n):
            raise ValueError(f"env_ids must be in [0, {self.n}), got {ids.tolist()}")
        return ids

    def _rows(self, q, target, tactile, k: int) -> tuple[np.ndarray, np.ndarray]:
        q = _check("q", q, (k, C.NUM_JOINTS))
        target = _check("target", target, (k, C.NUM_JOINTS))
        tac = _check("tactile", tactile, (k, C.NUM_TAXELS, 3))
        tac = apply_modality(tac, self.spec.modality).reshape(k, TACTILE_DIM)   # taxel-major
        row = np.concatenate([q[:, self.perm], target[:, self.perm]], axis=1)
        return row, tac

    def reset(self, q, target, tactile, goal=None, env_ids=None) -> None:
        """Fill the whole history of env_ids (all if None) with this one reading.
        q, target: (k, 16); tactile: (k, 16, 3); goal: (k, 3) or None (keep the current goal)."""
        ids = self._ids(env_ids)
        row, tac = self._rows(q, target, tactile, len(ids))
        self.proprio[ids] = row[:, None, :]
        self.tactile[ids] = tac[:, None, :]
        if goal is not None:
            self.goal[ids] = _check("goal", goal, (len(ids), GOAL_DIM))

    def push(self, q, target, tactile) -> None:
        """Append one step for every env (oldest row dropped). Shapes as in `reset` with k = n."""
        row, tac = self._rows(q, target, tactile, self.n)
        self.proprio[:, :-1] = self.proprio[:, 1:].copy()
        self.proprio[:, -1] = row
        self.tactile[:, :-1] = self.tactile[:, 1:].copy()
        self.tactile[:, -1] = tac

    def actor_obs(self) -> np.ndarray:
        """(n, obs_dim) float32: the last obs_history [q, tgt] rows, oldest first, then the goal."""
        k = self.spec.obs_history
        return np.concatenate([self.proprio[:, -k:].reshape(self.n, -1), self.goal], axis=1)

    def proprio_history(self) -> np.ndarray:
        """(n, long_history + history, 32) float32 copy."""
        return self.proprio[:, self._rows_out]

    def tactile_history(self) -> np.ndarray:
        """(n, long_history + history, 48) float32 copy, taxel-major."""
        return self.tactile[:, self._rows_out]
