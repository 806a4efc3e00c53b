"""Finger-gait analysis: phase portraits (q, q_dot) and their Poincare sections.

The paper (sec. VI-C) compares, per finger motor, the standard deviation of the points where the
phase-portrait trajectory crosses a Poincare section; a larger spread means the policy visits
more joint states from cycle to cycle (more gait exploration). Here the section is the plane
q_dot = 0 crossed in one direction: ``"down"`` (q_dot goes + -> -, i.e. the joint's turning
points at maximum flexion) or ``"up"`` (- -> +, minimum). Each crossing is located by linear
interpolation between the two samples around it, and its intersection point is the joint
position there (rad).

Joint velocity noise makes q_dot flicker around zero near every turning point; counting each
flicker as a crossing would turn sensor noise into "gait exploration". A Schmitt trigger avoids
that: after a crossing, the next one only counts once q_dot has gone past the arming level
``h`` on the other side again (``h`` = a fraction of the joint's typical speed, with a floor).
"""
from __future__ import annotations

import dataclasses
from typing import Optional, Sequence

import numpy as np
from scipy.signal import savgol_filter

from tactile_iht.constants import FINGER_OF_JOINT, FINGERS, JOINT_NAMES, NUM_JOINTS

from .rollout import InputError, Rollout, check_joint_states


@dataclasses.dataclass
class GaitConfig:
    """How the Poincare sections are taken."""

    direction: str = "down"
    """Crossing direction of the section q_dot = 0: "down" (+ to -, flexion maxima) or "up"."""
    velocity: str = "auto"
    """q_dot source: "recorded" (JointState.velocity), "derivative" (smoothed dq/dt) or "auto"."""
    smooth_s: float = 0.05
    """Savitzky-Golay window for the derivative of q, s (0.05 s = 15 samples at 300 Hz)."""
    hysteresis_frac: float = 0.1
    """Arming level as a fraction of the joint's 95th-percentile |q_dot|."""
    hysteresis_min: float = 0.02
    """Floor of the arming level, rad/s (above encoder-noise speed, below any gait speed)."""
    min_crossings: int = 2
    """Crossings a joint needs for a spread: two crossings delimit one gait cycle."""
    ddof: int = 1
    """Delta degrees of freedom of the standard deviation (1: sample standard deviation)."""

    def __post_init__(self):
        if self.direction not in ("down", "up"):
            raise ValueError(f"direction must be 'down' or 'up', got {self.direction!r}")
        if self.velocity not in ("auto", "recorded", "derivative"):
            raise ValueError(f"velocity must be 'auto', 'recorded' or 'derivative', got {self.velocity!r}")
        if self.min_crossings < 2:
            raise ValueError(f"min_crossings must be >= 2 (a spread needs two points), got {self.min_crossings}")


def joint_velocity(t: np.ndarray, q: np.ndarray, qdot: Optional[np.ndarray] = None,
                   source: str = "auto", smooth_s: float = 0.05) -> tuple[np.ndarray, str]:
    """q_dot for the phase portrait. t: (T,) s; q, qdot: (T, J) rad, rad/s.

    Returns ((T, J) rad/s, the source used: "recorded" or "derivative"). The derivative is a
    Savitzky-Golay first derivative (quadratic, window ``smooth_s``) at the median sample
    spacing, which suppresses encoder quantisation without shifting turning points.
    """
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    have = qdot is not None and np.shape(qdot) == q.shape and np.all(np.isfinite(qdot))
    if source == "recorded" and not have:
        raise InputError("recorded joint velocities are missing or not finite (velocity='recorded')")
    if have and source != "derivative":
        return np.asarray(qdot, dtype=np.float64), "recorded"
    dt = float(np.median(np.diff(t)))
    window = int(round(smooth_s / dt)) | 1  # odd
    if window >= 5 and window <= len(t):
        return savgol_filter(q, window, 2, deriv=1, delta=dt, axis=0), "derivative"
    return np.gradient(q, t, axis=0), "derivative"


def section_crossings(t: np.ndarray, q: np.ndarray, v: np.ndarray, direction: str = "down",
                      arm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Crossings of the section v = 0 in ``direction`` for one joint.

    t, q, v: (T,) s, rad, rad/s. ``arm`` (rad/s, >= 0): a crossing counts only if |v| exceeded
    ``arm`` on the approaching side since the previous counted crossing (0: every sign change).
    Between samples i and i+1 with v_i > 0 >= v_{i+1} (direction "down"), the crossing is at
    fraction f = v_i / (v_i - v_{i+1}); t* = t_i + f (t_{i+1} - t_i), q* = q_i + f (q_{i+1} - q_i).
    Returns (t* (K,) s, q* (K,) rad).
    """
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    s = np.asarray(v, dtype=np.float64) * (1.0 if direction == "down" else -1.0)
    cand = np.flatnonzero((s[:-1] > 0.0) & (s[1:] <= 0.0))
    if arm > 0.0:
        armed_at = np.flatnonzero(s > arm)
        keep, last = [], -1
        for c in cand:
            k = np.searchsorted(armed_at, c, side="right") - 1
            if k >= 0 and armed_at[k] > last:
                keep.append(c)
                last = c
        cand = np.asarray(keep, dtype=np.int64)
    f = s[cand] / (s[cand] - s[cand + 1])
    return t[cand] + f * (t[cand + 1] - t[cand]), q[cand] + f * (q[cand + 1] - q[cand])


@dataclasses.dataclass
class Sections:
    """Poincare sections of one rollout's 16 joints."""

    name: str
    policy: str
    object: str
    tilt: float
    velocity_source: str
    qdot: np.ndarray
    """(T, 16) rad/s: the velocity the sections were taken on (for plotting)."""
    points: list
    """16 arrays (K_j,) rad: intersection points per joint, CAN order."""
    times: list
    """16 arrays (K_j,) s: crossing times per joint."""
    std: np.ndarray
    """(16,) rad: spread of the intersection points (NaN: fewer than min_crossings)."""

    @property
    def counts(self) -> np.ndarray:
        """(16,) number of crossings per joint."""
        return np.array([len(p) for p in self.points])


def rollout_sections(r: Rollout, cfg: GaitConfig = GaitConfig()) -> Sections:
    """Poincare sections of all 16 joints of one rollout.

    Raises :class:`InputError` when the rollout has no usable joint states or is too short for a
    single gait cycle (no joint crosses the section ``cfg.min_crossings`` times).
    """
    check_joint_states(r)
    t = np.asarray(r.t, dtype=np.float64)
    q = np.asarray(r.q, dtype=np.float64)
    try:
        v, src = joint_velocity(t, q, r.qdot, cfg.velocity, cfg.smooth_s)
    except InputError as e:
        raise InputError(f"{r.name}: {e}") from None
    points, times, std = [], [], np.full(NUM_JOINTS, np.nan)
    for j in range(NUM_JOINTS):
        arm = max(cfg.hysteresis_min, cfg.hysteresis_frac * float(np.percentile(np.abs(v[:, j]), 95)))
        tj, pj = section_crossings(t, q[:, j], v[:, j], cfg.direction, arm)
        times.append(tj)
        points.append(pj)
        if len(pj) >= cfg.min_crossings:
            std[j] = float(np.std(pj, ddof=cfg.ddof))
    best = max(len(p) for p in points)
    if best < cfg.min_crossings:
        raise InputError(
            f"{r.name}: too short for one gait cycle: in {t[-1] - t[0]:.2f} s of joint states no joint "
            f"crosses the section q_dot = 0 ({cfg.direction}) more than {best} time(s); need "
            f"{cfg.min_crossings} (a recording shorter than a cycle, or fingers that do not cycle)")
    return Sections(r.name, r.policy, r.object, float(r.tilt), src, v, points, times, std)


def finger_means(std: np.ndarray) -> dict:
    """Mean spread per finger over its joints that have one. std: (16,) rad -> {finger: rad}."""
    fingers = np.array(FINGER_OF_JOINT)
    out = {}
    for f in FINGERS:
        vals = std[fingers == f]
        out[f] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")
    return out


def spread_table(sections: Sequence[Sections], by: Sequence[str] = ("policy",),
                 reference: Optional[str] = None) -> list[dict]:
    """Section spread per group and finger (the paper's per-policy comparison).

    For each group (keys of ``by`` among policy, object, tilt): per finger, the mean over the
    group's rollouts of the finger mean (over its joints) of the per-rollout spread, rad; ``all``
    = mean over the 16 joints. With ``reference`` (a policy label), ``all_vs_ref_pct`` is the
    change of ``all`` relative to the reference policy's rows with the same other keys, %.
    Returns rows (dicts) in first-appearance order.
    """
    groups: dict = {}
    for s in sections:
        key = tuple(getattr(s, k) for k in by)
        groups.setdefault(key, []).append(s)
    rows = []
    for key, members in groups.items():
        row = dict(zip(by, key))
        row["n_rollouts"] = len(members)
        per_finger = [finger_means(m.std) for m in members]
        for f in FINGERS:
            vals = np.array([pf[f] for pf in per_finger])
            row[f] = float(np.nanmean(vals)) if np.any(np.isfinite(vals)) else float("nan")
        alls = np.array([np.nanmean(m.std) if np.any(np.isfinite(m.std)) else np.nan for m in members])
        row["all"] = float(np.nanmean(alls)) if np.any(np.isfinite(alls)) else float("nan")
        rows.append(row)
    if reference is not None and "policy" in by:
        for row in rows:
            ref = [r for r in rows if r["policy"] == reference
                   and all(r[k] == row[k] for k in by if k != "policy")]
            val = ref[0]["all"] if ref else float("nan")
            row["all_vs_ref_pct"] = 100.0 * (row["all"] / val - 1.0) if val and np.isfinite(val) else float("nan")
    return rows


def joint_rows(sections: Sequence[Sections]) -> list[dict]:
    """Long-format rows: one per rollout and joint (name, finger, crossings, spread rad)."""
    rows = []
    for s in sections:
        for j in range(NUM_JOINTS):
            rows.append({"rollout": s.name, "policy": s.policy, "object": s.object, "tilt": s.tilt,
                         "joint": JOINT_NAMES[j], "finger": FINGER_OF_JOINT[j],
                         "crossings": len(s.points[j]), "std_rad": float(s.std[j]),
                         "velocity": s.velocity_source})
    return rows
