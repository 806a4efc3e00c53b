"""The reward as a dict of named terms (facts 1.9 with the paper's scales), pure numpy.

Every input is per env, in the reskin_pad frame (x = translation direction) and SI units.
Term values are unscaled; ``total = sum(scale_k * term_k)``. Where this differs from the release:
the object's end points use the *scaled* length; r_force uses finger forces normalized by the
largest possible |sum of 4 joint torques| (4 x 0.7 N*m), so its 500 weight is commensurate; a
one-time drop penalty is added (rl_feasibility.md); two terms make holding at the goal stable:
r_overshoot (how far the object has gone past its goal displacement) and r_speed (object speed
above RewardConfig.speed_max).
"""
from __future__ import annotations

import numpy as np

from .config import RewardConfig

TAU_FINGER_MAX = 4 * 0.7   # N*m: the largest |sum of one finger's joint torques|


def finger_forces(tau: np.ndarray) -> np.ndarray:
    """(N, 16) joint torques, CAN order -> (N, 4) |sum per finger| / (4 * 0.7), in [0, 1]."""
    return np.abs(tau.reshape(-1, 4, 4).sum(-1)) / TAU_FINGER_MAX


def reward_terms(obj_pos: np.ndarray, obj_axis: np.ndarray, length: np.ndarray, goal: np.ndarray,
                 q: np.ndarray, q_init: np.ndarray, qd: np.ndarray, tau: np.ndarray,
                 dropped: np.ndarray, cfg: RewardConfig, disp: np.ndarray, goal_disp: np.ndarray,
                 linvel: np.ndarray) -> dict[str, np.ndarray]:
    """obj_pos (N, 3) m, obj_axis (N, 3) unit object long axis, length (N,) scaled object length m,
    goal (N, 3) m, q/q_init/qd/tau (N, 16), dropped (N,) bool (terminated by a drop this step),
    disp (N,) m the object's displacement along the translation axis since the start, goal_disp
    (N,) m the goal displacement, linvel (N, 3) m/s object velocity. Returns {name: (N,) float64},
    unscaled."""
    d2 = ((obj_pos - goal) ** 2).sum(-1)
    ends = obj_axis * length[:, None]          # end1 - end2
    ff = finger_forces(tau)
    return {
        "r_iht": -d2,
        "r_rotp": -(ends[:, 1] ** 2 + ends[:, 2] ** 2),
        "r_goal": (d2 < cfg.goal_eps_sq).astype(np.float64),
        "r_drop": np.clip(obj_pos[:, 2] - cfg.drop_height, -1.0, 0.0),
        "r_pose": ((q - q_init) ** 2).sum(-1),
        "r_work": ((np.abs(tau) * np.abs(qd)).sum(-1)) ** 2,
        "r_torque": (tau ** 2).sum(-1),
        "r_force": -np.minimum(ff.var(-1, ddof=1), 1.0),
        "r_drop_terminal": dropped.astype(np.float64),
        "r_overshoot": np.maximum(disp - goal_disp, 0.0),
        "r_speed": np.maximum(np.linalg.norm(linvel, axis=-1) - cfg.speed_max, 0.0),
    }


def scales(cfg: RewardConfig) -> dict[str, float]:
    return {"r_iht": cfg.iht, "r_rotp": cfg.rotp, "r_goal": cfg.goal, "r_drop": cfg.drop, "r_pose": cfg.pose,
            "r_work": cfg.work, "r_torque": cfg.torque, "r_force": cfg.force, "r_drop_terminal": cfg.drop_terminal,
            "r_overshoot": cfg.overshoot, "r_speed": cfg.speed}


def total_reward(terms: dict[str, np.ndarray], cfg: RewardConfig) -> np.ndarray:
    s = scales(cfg)
    return sum(s[k] * v for k, v in terms.items())


def curriculum_scale(schedule: float | tuple[float, float, float, float], agent_steps: int) -> float:
    """A reward scale as the release defines it (facts 1.9): a scalar, or [init, final, start, end]
    in agent steps, linear from init (at start) to final (at end), discretized to 5 % steps."""
    if isinstance(schedule, (int, float)):
        return float(schedule)
    init, final, start, end = schedule
    if end <= start:
        raise ValueError(f"reward curriculum needs end > start, got start={start}, end={end}")
    frac = min(max((agent_steps - start) / (end - start), 0.0), 1.0)
    frac = np.floor(frac * 20 + 1e-9) / 20
    return float(init + (final - init) * frac)


def parse_reward_override(text: str) -> tuple[str, float | tuple[float, float, float, float]]:
    """'pose=-0.3' or 'pose=0,-0.3,0,2e6' -> (field name of RewardConfig, scalar or 4-tuple)."""
    from dataclasses import fields
    name, sep, value = text.partition("=")
    names = [f.name for f in fields(RewardConfig) if f.name not in ("goal_eps_sq", "drop_height", "speed_max")]
    if not sep or name not in names:
        raise ValueError(f"reward override must be NAME=VALUE or NAME=init,final,start,end with NAME one of "
                         f"{names}, got {text!r}")
    try:
        parts = [float(v) for v in value.split(",")]
    except ValueError:
        raise ValueError(f"reward override {text!r}: values must be numbers") from None
    if len(parts) == 1:
        return name, parts[0]
    if len(parts) != 4:
        raise ValueError(f"reward override {text!r}: give one value or four (init, final, start, end)")
    if parts[3] <= parts[2]:
        raise ValueError(f"reward override {text!r}: end must be > start")
    return name, tuple(parts)
