"""The paper's tactile skin model (its section III), vectorized over environments.

For taxel k and object surface point i, with sensing threshold T_ik (the release's 0.0275 m from
the taxel origin, times U(0.85, 1.15) per env, point and taxel, redrawn per episode):

    P_ik = max(T_ik - l_ik, 0)                 l_ik = |p_i - s_k| (3D)
    S_z,k = sum_i P_ik / D                     D = (points per m^2 of object surface) / 1e5
    S_x,k = S_z,k * (v_x + w_x),  S_y,k = S_z,k * (v_y + w_y)

v and w are the object's linear and angular velocity expressed in the pad frame (x along the
translation direction, y toward the wrist, z the pad normal), so the signals follow the hand when
it tilts. Thresholding with eps = 1e-2 gives S_x, S_y in {-1, 0, 1} and S_z in {0, 1}; 3 % of the
eligible elements are then replaced by uniformly random allowed values.

Where this differs from the release (facts 3), on purpose: D is computed from the sampled surface
area (caps included) instead of the side area only; the modality masks the paper describes are
applied (the release only changed the noise); noise is an independent 3 % per element (Bernoulli)
instead of an exact count per batch; velocities are expressed in the pad frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import constants as C

MODALITIES = ("s3_axis", "u3_axis", "signed_shear", "normal_only", "proprio_only")
MODALITY_HAS_TACTILE = {m: m != "proprio_only" for m in MODALITIES}


def check_modality(modality: str) -> str:
    if modality not in MODALITIES:
        raise ValueError(f"unknown tactile modality {modality!r}; allowed: {', '.join(MODALITIES)}")
    return modality


@dataclass
class SkinConfig:
    """Parameters of the skin model (defaults: the release's values)."""

    sense_radius: float = C.TAXEL_SENSE_RADIUS
    """Nominal sensing threshold from each taxel origin, m."""
    threshold_noise: float = C.TAXEL_THRESHOLD_NOISE
    """Relative +- range of the per-point, per-taxel threshold noise."""
    eps: float = C.TACTILE_EPS
    """Deadband of the thresholded signals."""
    flip_prob: float = C.TACTILE_FLIP_FRACTION
    """Probability that an eligible element is replaced by a random allowed value."""
    modality: str = "s3_axis"
    """One of MODALITIES."""

    def __post_init__(self) -> None:
        check_modality(self.modality)
        if not (0.0 < self.sense_radius < 0.1):
            raise ValueError(f"sense_radius must be in (0, 0.1) m, got {self.sense_radius}")
        if not (0.0 <= self.threshold_noise < 1.0):
            raise ValueError(f"threshold_noise must be in [0, 1), got {self.threshold_noise}")
        if not (0.0 <= self.flip_prob <= 1.0):
            raise ValueError(f"flip_prob must be in [0, 1], got {self.flip_prob}")
        if self.eps < 0:
            raise ValueError(f"eps must be >= 0, got {self.eps}")


def threshold(signals: np.ndarray, eps: float = C.TACTILE_EPS) -> np.ndarray:
    """Continuous (..., 16, 3) -> S_x, S_y in {-1,0,1}, S_z in {0,1} (float32)."""
    s = np.asarray(signals)
    out = np.where(np.abs(s) < eps, 0.0, np.sign(s)).astype(np.float32)
    out[..., 2] = np.abs(out[..., 2])
    return out


def apply_modality(signs: np.ndarray, modality: str) -> np.ndarray:
    """The paper's ablation masks on (..., 16, 3) signs: U3-Axis takes |shear|, signed shear only
    zeroes z, normal only zeroes x and y, proprio only zeroes everything."""
    check_modality(modality)
    out = np.array(signs, dtype=np.float32, copy=True)
    if modality == "u3_axis":
        out[..., :2] = np.abs(out[..., :2])
    elif modality == "signed_shear":
        out[..., 2] = 0.0
    elif modality == "normal_only":
        out[..., :2] = 0.0
    elif modality == "proprio_only":
        out[...] = 0.0
    return out


def add_flip_noise(signs: np.ndarray, modality: str, prob: float, rng: np.random.Generator) -> np.ndarray:
    """Replace each eligible element with probability `prob` by a uniform random allowed value
    (after masking, so masked channels stay zero). (..., 16, 3) -> same."""
    check_modality(modality)
    out = np.array(signs, dtype=np.float32, copy=True)
    if modality == "proprio_only" or prob <= 0:
        return out
    hit = rng.random(out.shape) < prob
    shear_vals = np.array([0.0, 1.0], np.float32) if modality == "u3_axis" else np.array([-1.0, 0.0, 1.0], np.float32)
    rand_shear = shear_vals[rng.integers(0, len(shear_vals), out.shape[:-1] + (2,))]
    rand_z = rng.integers(0, 2, out.shape[:-1]).astype(np.float32)
    if modality != "normal_only":
        out[..., :2] = np.where(hit[..., :2], rand_shear, out[..., :2])
    if modality != "signed_shear":
        out[..., 2] = np.where(hit[..., 2], rand_z, out[..., 2])
    return out


class SkinModel:
    """Batched skin model for N environments with P object points each.

    points: (N, P, 3) object-frame point clouds (each env at its own scale), area: (N,) m^2.
    """

    def __init__(self, points: np.ndarray, area: np.ndarray, cfg: SkinConfig | None = None, seed: int = 0):
        self.cfg = cfg or SkinConfig()
        pts = np.asarray(points, dtype=np.float32)
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise ValueError(f"points must have shape (N, P, 3), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("point cloud contains non-finite values")
        area = np.broadcast_to(np.asarray(area, dtype=np.float64), (pts.shape[0],))
        if np.any(area <= 0):
            raise ValueError(f"area must be > 0 for every env, got {area}")
        self.points = pts
        self.n_env, self.n_points = pts.shape[:2]
        # D = points per m^2 / 1e5, per env. (N,)
        self.density = (self.n_points / area / C.POINT_DENSITY_NORMALISER).astype(np.float32)
        self.taxels = C.TAXEL_POS_PAD.astype(np.float32)            # (16, 3)
        self._taxels_t2 = np.ascontiguousarray(-2.0 * self.taxels.T)  # (3, 16) float32
        self._taxel_sq = (self.taxels ** 2).sum(-1).astype(np.float32)  # (16,)
        r = self.cfg.sense_radius * (1 + self.cfg.threshold_noise)
        self._box = (self.taxels.min(0) - r, self.taxels.max(0) + r)                 # pad-frame bounds
        self.rng = np.random.default_rng(seed)
        self.thresholds = np.empty((self.n_env, self.n_points, C.NUM_TAXELS), np.float32)
        self.resample_noise()

    def resample_noise(self, env_ids: np.ndarray | None = None) -> None:
        """Redraw the per-point, per-taxel threshold noise (at each reset)."""
        ids = np.arange(self.n_env) if env_ids is None else np.asarray(env_ids)
        a = self.cfg.threshold_noise
        self.thresholds[ids] = self.cfg.sense_radius * self.rng.uniform(
            1 - a, 1 + a, (len(ids), self.n_points, C.NUM_TAXELS)).astype(np.float32)

    def penetration_sum(self, obj_pos: np.ndarray, obj_rot: np.ndarray, pad_pos: np.ndarray,
                        pad_rot: np.ndarray, env_ids: np.ndarray | None = None) -> np.ndarray:
        """sum_i P_ik per env and taxel, m. Poses in the world: pos (n, 3), rot (n, 3, 3). -> (n, 16).

        Only points inside the box that bounds every taxel's largest sensing sphere can contribute,
        so the (point x taxel) distances are computed for those alone (typically 15-30 % of the
        cloud); the result is exact."""
        ids = np.arange(self.n_env) if env_ids is None else np.asarray(env_ids)
        n = len(ids)
        pad_rot_t = np.swapaxes(np.asarray(pad_rot, np.float32), -1, -2)
        rel_rot = pad_rot_t @ np.asarray(obj_rot, np.float32)                                  # (n,3,3)
        rel_pos = np.einsum("nij,nj->ni", pad_rot_t, np.asarray(obj_pos, np.float32) - np.asarray(pad_pos, np.float32))
        p = np.matmul(self.points[ids], np.swapaxes(rel_rot, -1, -2))                          # (n,P,3) pad frame
        p += rel_pos[:, None, :]
        lo, hi = self._box
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        keep = (z <= hi[2]) & (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])            # (n,P)
        ei, pi = np.nonzero(keep)
        out = np.zeros((n, C.NUM_TAXELS), np.float32)
        if len(ei) == 0:
            return out
        q = p[ei, pi]                                                                          # (M,3)
        d2 = q @ self._taxels_t2                                                               # (M,16)
        d2 += (q * q).sum(-1, keepdims=True)
        d2 += self._taxel_sq
        pen = np.maximum(self.thresholds[ids[ei], pi] - np.sqrt(np.maximum(d2, 0.0)), 0.0)
        starts = np.flatnonzero(np.r_[True, ei[1:] != ei[:-1]])
        out[ei[starts]] = np.add.reduceat(pen, starts, axis=0)
        return out

    def continuous(self, obj_pos, obj_rot, pad_pos, pad_rot, lin_vel, ang_vel,
                   env_ids: np.ndarray | None = None) -> np.ndarray:
        """Continuous (S_x, S_y, S_z) per env and taxel, (n, 16, 3) float32. lin_vel, ang_vel: the
        object's velocity in the world (m/s, rad/s), (n, 3)."""
        ids = slice(None) if env_ids is None else np.asarray(env_ids)
        sz = self.penetration_sum(obj_pos, obj_rot, pad_pos, pad_rot, env_ids) / self.density[ids][:, None]
        pad_rot_t = np.swapaxes(np.asarray(pad_rot, np.float32), -1, -2)
        vw = np.einsum("nij,nj->ni", pad_rot_t, np.asarray(lin_vel, np.float32) + np.asarray(ang_vel, np.float32))
        out = np.empty(sz.shape + (3,), np.float32)
        out[..., 0] = sz * vw[:, None, 0]
        out[..., 1] = sz * vw[:, None, 1]
        out[..., 2] = sz
        return out

    def observe(self, obj_pos, obj_rot, pad_pos, pad_rot, lin_vel, ang_vel,
                env_ids: np.ndarray | None = None, noise: bool = True,
                rng: np.random.Generator | None = None) -> np.ndarray:
        """The policy's tactile input: threshold -> modality mask -> flip noise. (n, 16, 3) float32.
        Pass a per-thread `rng` when calling from several threads at once."""
        signs = threshold(self.continuous(obj_pos, obj_rot, pad_pos, pad_rot, lin_vel, ang_vel, env_ids), self.cfg.eps)
        signs = apply_modality(signs, self.cfg.modality)
        if noise:
            signs = add_flip_noise(signs, self.cfg.modality, self.cfg.flip_prob, rng or self.rng)
        return signs
