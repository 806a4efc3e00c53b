"""The paper's task metrics for one rollout (Sec. V "Metrics"), on plain arrays so that the
simulation evaluation and the bag evaluation call the same functions.

- success: the object's translation distance along the translation axis is greater than
  ``success_threshold_m`` (the paper: 0 mm) within the time limit (the paper: 120 s);
- max distance: the maximum displacement along the translation axis within the time limit, m;
- average velocity: along the translation axis, m/s. The paper does not define it further; here
  it is the max distance divided by the time at which it was first reached (the mean speed of
  the translation). ``mean_velocity_m_s`` (final displacement / duration) is reported too;
- goal reached: the object came within ``goal_tolerance_m`` of a known goal (the release's
  r_goal: squared distance < 0.0005 m^2, i.e. 2.236 cm).

The translation axis is the pad frame +x, which is world +y in the scene (constants docstring);
the object pose is in ``world``. A rollout ends early when the object drops: its height along
``up`` falls more than ``drop_height_m`` below the start; later samples are ignored.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

TRANSLATION_AXIS_WORLD = (0.0, 1.0, 0.0)
UP_WORLD = (0.0, 0.0, 1.0)
TIME_LIMIT_S = 120.0
GOAL_TOLERANCE_M = float(np.sqrt(0.0005))  # 0.02236 m
DROP_HEIGHT_M = 0.05


@dataclass
class RolloutMetrics:
    """Metrics of one rollout, SI units (m, s, m/s). NaN where undefined (no goal, no drop)."""

    success: bool
    max_distance_m: float
    avg_velocity_m_s: float
    mean_velocity_m_s: float
    final_distance_m: float
    time_to_max_s: float
    duration_s: float
    dropped: bool
    drop_time_s: float
    goal_reached: bool | None
    min_goal_distance_m: float
    time_to_goal_s: float
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) < 1e-9:
        raise ValueError(f"{name} must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / np.linalg.norm(v)


def translation_metrics_batch(t, position, alive=None, *, axis=TRANSLATION_AXIS_WORLD, up=UP_WORLD,
                              time_limit_s: float = TIME_LIMIT_S, success_threshold_m: float = 0.0,
                              goal=None, goal_tolerance_m: float = GOAL_TOLERANCE_M,
                              drop_height_m: float = DROP_HEIGHT_M) -> dict[str, np.ndarray]:
    """Metrics of E rollouts sampled at common times.

    t: (T,) s, increasing. position: (E, T, 3) m, object position in the world. alive: (E, T)
    bool, samples to use (e.g. False after a simulator reset); default all. goal: (3,) or
    (E, 3) m, or None. Returns a dict of (E,) arrays named like RolloutMetrics' fields.
    """
    t = np.asarray(t, dtype=np.float64)
    pos = np.asarray(position, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise ValueError(f"position must have shape (E, T, 3), got {pos.shape}")
    e, n = pos.shape[:2]
    if t.shape != (n,):
        raise ValueError(f"t must have shape ({n},) to match position {pos.shape}, got {t.shape}")
    if n == 0:
        raise ValueError("a rollout needs at least one sample, got T = 0")
    if n > 1 and np.any(np.diff(t) < 0):
        raise ValueError("t must be non-decreasing (sort the samples by time)")
    if time_limit_s <= 0:
        raise ValueError(f"time_limit_s must be > 0, got {time_limit_s}")
    ax, upv = _unit(axis, "axis"), _unit(up, "up")
    ok = np.ones((e, n), bool) if alive is None else np.asarray(alive, bool)
    if ok.shape != (e, n):
        raise ValueError(f"alive must have shape ({e}, {n}), got {ok.shape}")
    ok = ok & np.all(np.isfinite(pos), axis=-1)
    first = np.argmax(ok, axis=1)
    has = ok.any(axis=1)
    p0 = pos[np.arange(e), first]                                  # (E, 3) start position
    rel = pos - p0[:, None, :]
    d = rel @ ax                                                   # (E, T) displacement along the axis
    h = rel @ upv
    t_rel = t[None, :] - t[first][:, None]                         # time since each rollout's start
    fell = ok & (h < -drop_height_m)
    dropped = fell.any(axis=1)
    drop_idx = np.where(dropped, np.argmax(fell, axis=1), n)
    idx = np.arange(n)[None, :]
    win = ok & (t_rel <= time_limit_s + 1e-9) & (idx < drop_idx[:, None]) & (t_rel >= 0)
    dm = np.where(win, d, -np.inf)
    imax = np.argmax(dm, axis=1)
    rows = np.arange(e)
    max_d = np.where(has, dm[rows, imax], np.nan)
    t_max = np.where(has, t_rel[rows, imax], np.nan)
    last = n - 1 - np.argmax(win[:, ::-1], axis=1)
    duration = np.where(has, t_rel[rows, last], np.nan)
    final_d = np.where(has, d[rows, last], np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        avg_v = np.where(t_max > 0, max_d / t_max, 0.0)
        mean_v = np.where(duration > 0, final_d / duration, 0.0)
    out = {
        "success": has & (max_d > success_threshold_m),
        "max_distance_m": max_d, "avg_velocity_m_s": np.where(has, avg_v, np.nan),
        "mean_velocity_m_s": np.where(has, mean_v, np.nan), "final_distance_m": final_d,
        "time_to_max_s": t_max, "duration_s": duration, "dropped": dropped,
        "drop_time_s": np.where(dropped, t_rel[rows, np.minimum(drop_idx, n - 1)], np.nan),
        "samples": win.sum(axis=1),
    }
    if goal is None:
        out["goal_reached"] = np.full(e, None, dtype=object)
        out["min_goal_distance_m"] = np.full(e, np.nan)
        out["time_to_goal_s"] = np.full(e, np.nan)
    else:
        g = np.broadcast_to(np.asarray(goal, dtype=np.float64), (e, 3))
        dist = np.where(win, np.linalg.norm(pos - g[:, None, :], axis=-1), np.inf)
        within = dist < goal_tolerance_m
        reached = within.any(axis=1)
        out["goal_reached"] = reached
        out["min_goal_distance_m"] = np.where(has, dist.min(axis=1), np.nan)
        out["time_to_goal_s"] = np.where(reached, t_rel[rows, np.argmax(within, axis=1)], np.nan)
    return out


def translation_metrics(t, position, **kwargs) -> RolloutMetrics:
    """Metrics of one rollout. t: (T,) s; position: (T, 3) m (world). Keyword arguments as
    :func:`translation_metrics_batch` (axis, up, time_limit_s, success_threshold_m, goal, ...)."""
    pos = np.asarray(position, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[-1] != 3:
        raise ValueError(f"position must have shape (T, 3), got {pos.shape}")
    alive = kwargs.pop("alive", None)
    b = translation_metrics_batch(t, pos[None], None if alive is None else np.asarray(alive)[None], **kwargs)
    vals = {k: v[0] for k, v in b.items()}
    gr = vals["goal_reached"]
    return RolloutMetrics(
        success=bool(vals["success"]), max_distance_m=float(vals["max_distance_m"]),
        avg_velocity_m_s=float(vals["avg_velocity_m_s"]), mean_velocity_m_s=float(vals["mean_velocity_m_s"]),
        final_distance_m=float(vals["final_distance_m"]), time_to_max_s=float(vals["time_to_max_s"]),
        duration_s=float(vals["duration_s"]), dropped=bool(vals["dropped"]), drop_time_s=float(vals["drop_time_s"]),
        goal_reached=None if gr is None else bool(gr), min_goal_distance_m=float(vals["min_goal_distance_m"]),
        time_to_goal_s=float(vals["time_to_goal_s"]), samples=int(vals["samples"]))
