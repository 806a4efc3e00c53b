"""The per-rollout arrays every analysis works on, and their checks.

A :class:`Rollout` is what one recording (robot bag) or one simulated evaluation episode gives:
joint states in CAN order, the policy's estimated extrinsics z_hat, the outcome and the group
labels. The bag loader (:mod:`.loader`) and the simulation evaluation both build these; the
analyses (:mod:`.latent`, :mod:`.gait`) only ever see arrays.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from tactile_iht.constants import EXTRINSICS_DIM, EXTRINSICS_NAMES, NUM_JOINTS


class InputError(ValueError):
    """A recording or rollout cannot be used for one analysis; the message says what is missing."""


@dataclasses.dataclass
class Rollout:
    """One rollout's arrays and labels.

    Times are seconds on the rollout's own clock (any origin; the analyses only use differences).
    ``q``/``qdot`` and ``z_hat`` may have different time bases (300 Hz joint states, 20 Hz policy):
    ``t`` belongs to ``q``/``qdot``, ``t_z`` to ``z_hat`` (``None``: same as ``t``).
    An array that the recording lacks is ``None``; the analysis that needs it then skips the
    rollout with a message instead of failing the whole run.
    """

    name: str
    """Recording path or episode id, used in every message and table."""
    policy: str
    """Policy label (group), e.g. ``S3-Axis`` or ``Proprio-Only``."""
    object: str = ""
    """Object label (group), e.g. ``hammer``."""
    tilt: float = 0.0
    """Hand tilt against gravity (group), deg."""
    t: Optional[np.ndarray] = None
    """Joint-state times: (T,) float64, s, strictly increasing."""
    q: Optional[np.ndarray] = None
    """Joint positions: (T, 16) float64, rad, CAN order (constants.JOINT_NAMES)."""
    qdot: Optional[np.ndarray] = None
    """Joint velocities: (T, 16) float64, rad/s, CAN order; ``None``: derive from ``q``."""
    z_hat: Optional[np.ndarray] = None
    """Estimated extrinsics: (Tz, 8) float64, the policy's latent units."""
    t_z: Optional[np.ndarray] = None
    """Times of ``z_hat``: (Tz,) float64, s; ``None``: ``z_hat`` is sampled at ``t``."""
    success: Optional[bool] = None
    """Outcome (paper: object translated > 0 mm within 120 s); ``None``: unknown."""
    distance: Optional[float] = None
    """Maximum object translation along the task axis, m (``None``: no object pose)."""
    notes: list = dataclasses.field(default_factory=list)
    """Non-fatal remarks from loading (e.g. messages dropped for repeated stamps)."""
    absent: dict = dataclasses.field(default_factory=dict)
    """Why an array is ``None``, from the loader: {"joint_states" | "z_hat": reason}."""

    @property
    def group(self) -> tuple:
        """(policy, object, tilt): the paper's grouping of rollouts."""
        return (self.policy, self.object, float(self.tilt))


def check_joint_states(r: Rollout) -> None:
    """Raise :class:`InputError` unless ``r`` has usable joint states (t, q and optional qdot)."""
    if r.t is None or r.q is None:
        raise InputError(r.absent.get("joint_states")
                         or f"{r.name}: no joint states (needs t and q, (T, {NUM_JOINTS}) rad)")
    t = np.asarray(r.t, dtype=np.float64)
    q = np.asarray(r.q, dtype=np.float64)
    if t.ndim != 1 or q.shape != (t.shape[0], NUM_JOINTS):
        raise InputError(f"{r.name}: joint states have t {t.shape} and q {q.shape}; "
                         f"expected (T,) and (T, {NUM_JOINTS})")
    if t.shape[0] < 3:
        raise InputError(f"{r.name}: only {t.shape[0]} joint-state samples")
    if np.any(np.diff(t) <= 0):
        raise InputError(f"{r.name}: joint-state times are not strictly increasing")
    if not np.all(np.isfinite(q)):
        raise InputError(f"{r.name}: joint positions contain NaN or inf")
    if r.qdot is not None and np.shape(r.qdot) != q.shape:
        raise InputError(f"{r.name}: qdot has shape {np.shape(r.qdot)}, expected {q.shape}")


def check_extrinsics(r: Rollout) -> None:
    """Raise :class:`InputError` unless ``r`` has usable z_hat ((Tz, 8), finite, Tz >= 2)."""
    if r.z_hat is None or len(r.z_hat) == 0:
        raise InputError(r.absent.get("z_hat") or f"{r.name}: no estimated extrinsics z_hat "
                         f"({EXTRINSICS_DIM} values {EXTRINSICS_NAMES[0]}..{EXTRINSICS_NAMES[-1]})")
    z = np.asarray(r.z_hat, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != EXTRINSICS_DIM:
        raise InputError(f"{r.name}: z_hat has shape {z.shape}, expected (Tz, {EXTRINSICS_DIM})")
    if z.shape[0] < 2:
        raise InputError(f"{r.name}: only {z.shape[0]} z_hat sample(s); need at least 2")
    if not np.all(np.isfinite(z)):
        raise InputError(f"{r.name}: z_hat contains NaN or inf")


_ARRAYS = ("t", "q", "qdot", "z_hat", "t_z")


def save_rollout(r: Rollout, path) -> None:
    """Write ``r`` to an ``.npz`` (no pickles): the arrays that are not ``None`` plus the labels.

    The simulation evaluation writes these so that the CLI's manifest can list simulated
    rollouts next to robot recordings.
    """
    data = {k: np.asarray(getattr(r, k), dtype=np.float64) for k in _ARRAYS if getattr(r, k) is not None}
    data.update(policy=np.str_(r.policy), object=np.str_(r.object), tilt=np.float64(r.tilt),
                success=np.int8(-1 if r.success is None else int(r.success)),
                distance=np.float64(np.nan if r.distance is None else r.distance))
    np.savez_compressed(path, **data)


def load_rollout_npz(path) -> Rollout:
    """Read a rollout written by :func:`save_rollout` (labels may be overridden by the caller)."""
    try:
        with np.load(path, allow_pickle=False) as f:
            d = {k: f[k] for k in f.files}
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: not a rollout .npz ({e})") from None
    if "policy" not in d:
        raise InputError(f"{path}: not a rollout .npz (no 'policy'; keys {sorted(d)})")
    s = int(d.get("success", -1))
    dist = float(d.get("distance", np.nan))
    return Rollout(name=str(path), policy=str(d["policy"]), object=str(d.get("object", "")),
                   tilt=float(d.get("tilt", 0.0)), success=None if s < 0 else bool(s),
                   distance=None if np.isnan(dist) else dist, **{k: d.get(k) for k in _ARRAYS})
