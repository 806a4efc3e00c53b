"""The policy's observation/action contract, carried inside every checkpoint.

A :class:`PolicySpec` is everything a deployment needs to feed the network exactly as training
did and to turn its output into joint targets: joint names (CAN order, the contract), the policy's
internal joint order, action scale, target-clipping limits, tactile modality, history lengths,
control rate, extrinsics size, goal and normalizer statistics. ``to_dict``/``from_dict`` round-trip
through plain Python types so the checkpoint loads with ``torch.load(weights_only=True)``.

Observation layout (policy order = index, thumb, middle, ring; see constants.POLICY_FROM_CAN):
- actor obs (obs_dim = 3 * 32 + 3 = 99): [q_{t-2}, tgt_{t-2}, q_{t-1}, tgt_{t-1}, q_t, tgt_t, goal],
  q = measured joint angles (rad), tgt = the joint targets the hand is holding (rad), goal = the
  goal *minus the object's start*, in the ``reskin_pad`` frame (m; x = translation direction): the
  task is "move the object d along x from where it is now", (d, 0, 0).
- student history (long_history + history, 32 / 48): first long_history rows taken every
  long_stride steps (oldest first; the long context: how far the object has gone), then the last
  history rows. Proprio rows are [q, tgt]; tactile rows taxel-major [t1x, t1y, t1z, t2x, ...].

Version 2 (this code) changed the goal from an absolute pad-frame position to a displacement from
the start and added the long context; version-1 checkpoints are refused.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .. import constants as C
from ..tactile.skin import MODALITIES, check_modality

SPEC_VERSION = 2
PROPRIO_DIM = 2 * C.NUM_JOINTS          # [q, target] per step
TACTILE_DIM = 3 * C.NUM_TAXELS          # 48, taxel-major
GOAL_DIM = 3
# Default goal (pad frame, m, from the object's start): 4 cm along the translation direction. The
# node overrides it with a parameter. Training draws U(2, 10) cm capped so the goal stays on the pad.
DEFAULT_GOAL = (0.04, 0.0, 0.0)


def _floats(x, n: int | None, name: str) -> list[float]:
    arr = np.asarray(x, dtype=np.float64).reshape(-1)
    if n is not None and arr.shape != (n,):
        raise ValueError(f"PolicySpec.{name} must have {n} values, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"PolicySpec.{name} must be finite")
    return arr.tolist()


@dataclass
class Normalizer:
    """Frozen running statistics: normalized = clip((x - mean) / sqrt(var + eps), -clip, clip)."""

    mean: list[float]
    var: list[float]
    clip: float = 5.0
    eps: float = 1e-5

    def __post_init__(self) -> None:
        self.mean = _floats(self.mean, None, "normalizer.mean")
        self.var = _floats(self.var, len(self.mean), "normalizer.var")
        if min(self.var) < 0:
            raise ValueError("normalizer variance must be >= 0")

    @staticmethod
    def identity(n: int) -> "Normalizer":
        return Normalizer(mean=[0.0] * n, var=[1.0] * n)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """x: (..., n) -> float32, same shape."""
        m = np.asarray(self.mean, np.float32)
        s = np.sqrt(np.asarray(self.var, np.float32) + self.eps)
        return np.clip((np.asarray(x, np.float32) - m) / s, -self.clip, self.clip)


@dataclass
class PolicySpec:
    """Observation/action contract of one trained policy (defaults = this project's training)."""

    modality: str = "s3_axis"
    """Tactile modality the policy was trained with (tactile_iht.tactile.skin.MODALITIES)."""
    kind: str = "student"
    """"teacher" (needs privileged state: simulation only) or "student" (proprio + tactile)."""
    joint_names: list[str] = field(default_factory=lambda: list(C.JOINT_NAMES))
    """Joint names in CAN order; every (16,) array outside the network is in this order."""
    policy_from_can: list[int] = field(default_factory=lambda: C.POLICY_FROM_CAN.tolist())
    """policy slot k holds CAN joint policy_from_can[k] (constants.POLICY_FROM_CAN)."""
    action_scale: float = 1.0 / 24.0
    """rad per unit action: target_t = clip(target_{t-1} + action_scale * a_t, lower, upper)."""
    joint_lower: list[float] = field(default_factory=lambda: C.JOINT_LOWER.tolist())
    """Target clipping lower limits, rad, CAN order."""
    joint_upper: list[float] = field(default_factory=lambda: C.JOINT_UPPER.tolist())
    """Target clipping upper limits, rad, CAN order."""
    obs_history: int = 3
    """Steps of [q, target] in the actor observation."""
    history: int = 30
    """Recent steps of proprio and tactile history fed to the student encoder."""
    long_history: int = 0
    """Long-context rows before the recent ones, one every long_stride steps (0 = none)."""
    long_stride: int = 1
    """Control steps between long-context rows."""
    control_hz: float = C.POLICY_HZ
    """Policy rate, Hz."""
    extrinsics_dim: int = C.EXTRINSICS_DIM
    """Size of z / z_hat."""
    priv_dim: int = 0
    """Privileged vector size (teacher input); 0 when unknown."""
    goal: list[float] = field(default_factory=lambda: list(DEFAULT_GOAL))
    """Default goal, the object's displacement from its start in the reskin_pad frame, m."""
    initial_pose: list[float] = field(default_factory=lambda: C.HOME_POSE.tolist())
    """A grasp pose the policy was trained from (rad, CAN order): where deployment should start."""
    obs_norm: Normalizer | None = None
    """Actor-observation statistics (obs_dim,)."""
    proprio_norm: Normalizer | None = None
    """Per-feature proprio statistics (32,), shared over the history steps."""
    priv_norm: Normalizer | None = None
    """Privileged-vector statistics (priv_dim,), teacher only."""
    version: int = SPEC_VERSION
    """Spec format version."""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def obs_dim(self) -> int:
        return self.obs_history * PROPRIO_DIM + GOAL_DIM

    @property
    def seq_len(self) -> int:
        """Rows of the student history: long_history + history."""
        return int(self.long_history) + int(self.history)

    @property
    def buffer_len(self) -> int:
        """Control steps the observation builder keeps."""
        return max(int(self.history), int(self.long_stride) * (int(self.long_history) - 1) + 1)

    @property
    def tactile_dim(self) -> int:
        return TACTILE_DIM

    @property
    def proprio_dim(self) -> int:
        return PROPRIO_DIM

    def validate(self) -> None:
        check_modality(self.modality)
        if self.kind not in ("teacher", "student"):
            raise ValueError(f"PolicySpec.kind must be 'teacher' or 'student', got {self.kind!r}")
        if list(self.joint_names) != list(C.JOINT_NAMES):
            raise ValueError(f"PolicySpec.joint_names must be {list(C.JOINT_NAMES)} (CAN order), got {self.joint_names}")
        self.policy_from_can = [int(i) for i in self.policy_from_can]
        if sorted(self.policy_from_can) != list(range(C.NUM_JOINTS)):
            raise ValueError(f"PolicySpec.policy_from_can must be a permutation of 0..15, got {self.policy_from_can}")
        if not (0.0 < float(self.action_scale) <= 0.5):
            raise ValueError(f"PolicySpec.action_scale must be in (0, 0.5] rad, got {self.action_scale}")
        self.joint_lower = _floats(self.joint_lower, C.NUM_JOINTS, "joint_lower")
        self.joint_upper = _floats(self.joint_upper, C.NUM_JOINTS, "joint_upper")
        if np.any(np.asarray(self.joint_lower) >= np.asarray(self.joint_upper)):
            raise ValueError("PolicySpec.joint_lower must be below joint_upper for every joint")
        if not (1 <= int(self.obs_history) <= 10):
            raise ValueError(f"PolicySpec.obs_history must be in [1, 10], got {self.obs_history}")
        if not (self.obs_history <= int(self.history) <= 100):
            raise ValueError(f"PolicySpec.history must be in [obs_history, 100], got {self.history}")
        if not (0 <= int(self.long_history) <= 100) or not (1 <= int(self.long_stride) <= 100):
            raise ValueError(f"PolicySpec.long_history must be in [0, 100] and long_stride in [1, 100], got "
                             f"{self.long_history} and {self.long_stride}")
        if not (1.0 <= float(self.control_hz) <= 1000.0):
            raise ValueError(f"PolicySpec.control_hz must be in [1, 1000], got {self.control_hz}")
        if not (1 <= int(self.extrinsics_dim) <= 64):
            raise ValueError(f"PolicySpec.extrinsics_dim must be in [1, 64], got {self.extrinsics_dim}")
        self.goal = _floats(self.goal, GOAL_DIM, "goal")
        self.initial_pose = _floats(self.initial_pose, C.NUM_JOINTS, "initial_pose")
        for name, n in (("obs_norm", self.obs_dim), ("proprio_norm", PROPRIO_DIM), ("priv_norm", self.priv_dim)):
            v = getattr(self, name)
            if isinstance(v, dict):
                v = Normalizer(**v)
                setattr(self, name, v)
            if v is not None and len(v.mean) != n:
                raise ValueError(f"PolicySpec.{name} has {len(v.mean)} values, expected {n}")

    def to_dict(self) -> dict:
        """Plain types only (weights_only-safe)."""
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "PolicySpec":
        if not isinstance(d, dict):
            raise ValueError(f"a PolicySpec must be a dict, got {type(d).__name__}")
        known = {f.name for f in fields(PolicySpec)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown PolicySpec fields {unknown}; known: {sorted(known)}")
        if int(d.get("version", 1)) != SPEC_VERSION:
            raise ValueError(f"PolicySpec version {d.get('version', 1)} is not supported: this code reads version "
                             f"{SPEC_VERSION} (the goal is a displacement from the start, and the student has a long "
                             "context); the checkpoint was trained for the old observation spec, retrain it or use "
                             "the shipped policies")
        return PolicySpec(**d)

    def action_to_can(self, a_policy: np.ndarray) -> np.ndarray:
        """Network output (..., 16) in policy order -> CAN order."""
        a = np.asarray(a_policy)
        out = np.empty_like(a)
        out[..., self.policy_from_can] = a
        return out

    def next_target(self, prev_target: np.ndarray, action_can: np.ndarray) -> np.ndarray:
        """The one target integrator (training and deployment): a is clipped to [-1, 1], then
        target_t = clip(target_{t-1} + action_scale * a, joint_lower, joint_upper). (..., 16) CAN, rad."""
        a = np.clip(np.asarray(action_can, dtype=np.float64), -1.0, 1.0)
        lo, hi = self.limits()
        return np.clip(np.asarray(prev_target, dtype=np.float64) + self.action_scale * a, lo, hi)

    def limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) (16,) float64, CAN order."""
        return np.asarray(self.joint_lower), np.asarray(self.joint_upper)

    def check_compatible(self, joint_names=None, modality: str | None = None, history: int | None = None) -> None:
        """Raise ValueError naming the first mismatch with what a deployment provides."""
        if joint_names is not None and list(joint_names) != list(self.joint_names):
            missing = sorted(set(self.joint_names) - set(joint_names))
            extra = sorted(set(joint_names) - set(self.joint_names))
            raise ValueError(f"joint names differ from the policy's: missing {missing}, unexpected {extra}"
                             + ("" if missing or extra else " (same names, different order)"))
        if modality is not None:
            check_modality(modality)
            if modality != self.modality:
                raise ValueError(f"tactile modality {modality!r} does not match the policy's {self.modality!r}")
        if history is not None and int(history) != int(self.history):
            raise ValueError(f"history length {history} does not match the policy's {self.history}")


__all__ = ["PolicySpec", "Normalizer", "MODALITIES", "PROPRIO_DIM", "TACTILE_DIM", "GOAL_DIM", "DEFAULT_GOAL"]
