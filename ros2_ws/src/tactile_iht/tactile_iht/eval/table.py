"""Table-I-style aggregation: rollouts grouped by (policy, object, tilt), success k out of N
with a 95 % Wilson interval, and distance / velocity as mean +- std over the *successful*
rollouts (as the paper's table) with a 95 % Student-t interval of the mean. std is the sample
standard deviation (ddof = 1; 0 for a single rollout)."""
from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, field
from typing import Iterable, Sequence

import numpy as np

from .metrics import RolloutMetrics

Z95 = 1.959963984540054


@dataclass
class Rollout:
    """One evaluated rollout and its labels."""

    policy: str
    object: str
    tilt_deg: float
    metrics: RolloutMetrics
    source: str = ""
    """Where it came from (a bag path, an environment index)."""


@dataclass
class TableRow:
    policy: str
    object: str
    tilt_deg: float
    n: int
    successes: int
    success_rate: float
    success_ci: tuple[float, float]
    distance_cm: tuple[float, float]
    """(mean, std) over successful rollouts, cm."""
    distance_ci_cm: tuple[float, float]
    velocity_cm_s: tuple[float, float]
    velocity_ci_cm_s: tuple[float, float]
    goal_reached: int | None = None
    sources: list[str] = field(default_factory=list)


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (nan, nan) for n = 0."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def mean_std_ci(x: Sequence[float]) -> tuple[float, float, tuple[float, float]]:
    """(mean, sample std, 95 % t interval of the mean); nan for no values, a zero-width interval
    for one value."""
    x = np.asarray(list(x), dtype=np.float64)
    if x.size == 0:
        return math.nan, math.nan, (math.nan, math.nan)
    m = float(x.mean())
    if x.size == 1:
        return m, 0.0, (m, m)
    from scipy.stats import t as student_t
    s = float(x.std(ddof=1))
    half = float(student_t.ppf(0.975, x.size - 1)) * s / math.sqrt(x.size)
    return m, s, (m - half, m + half)


def aggregate(rollouts: Iterable[Rollout]) -> list[TableRow]:
    """Group by (object, tilt, policy), in first-seen policy order within sorted object / tilt."""
    groups: dict[tuple[str, float, str], list[Rollout]] = {}
    policy_order: dict[str, int] = {}
    for r in rollouts:
        groups.setdefault((r.object, float(r.tilt_deg), r.policy), []).append(r)
        policy_order.setdefault(r.policy, len(policy_order))
    rows = []
    for key in sorted(groups, key=lambda k: (k[0], k[1], policy_order[k[2]])):
        obj, tilt, policy = key
        rs = groups[key]
        ok = [r for r in rs if r.metrics.success]
        dm, ds, dci = mean_std_ci([100 * r.metrics.max_distance_m for r in ok])
        vm, vs, vci = mean_std_ci([100 * r.metrics.avg_velocity_m_s for r in ok])
        goals = [r.metrics.goal_reached for r in rs if r.metrics.goal_reached is not None]
        rows.append(TableRow(policy=policy, object=obj, tilt_deg=tilt, n=len(rs), successes=len(ok),
                             success_rate=len(ok) / len(rs), success_ci=wilson_interval(len(ok), len(rs)),
                             distance_cm=(dm, ds), distance_ci_cm=dci, velocity_cm_s=(vm, vs), velocity_ci_cm_s=vci,
                             goal_reached=sum(goals) if goals else None, sources=[r.source for r in rs]))
    return rows


def _pm(ms: tuple[float, float]) -> str:
    return "Fail" if math.isnan(ms[0]) else f"{ms[0]:.2f} ± {ms[1]:.2f}"


def _ci(ci: tuple[float, float], scale: float = 1.0, digits: int = 2) -> str:
    return "–" if math.isnan(ci[0]) else f"[{ci[0] * scale:.{digits}f}, {ci[1] * scale:.{digits}f}]"


def markdown_table(rows: Sequence[TableRow]) -> str:
    """The table as Markdown: one section per object, rows by tilt and policy."""
    out = []
    for obj in dict.fromkeys(r.object for r in rows):
        out += [f"### {obj}", "",
                "| Hand tilt | Policy | Success | Success 95 % CI | Dist. (cm) | Dist. 95 % CI | Vel. (cm/s) | "
                "Vel. 95 % CI | Goal reached |",
                "|---|---|---|---|---|---|---|---|---|"]
        for r in (r for r in rows if r.object == obj):
            goal = "–" if r.goal_reached is None else f"{r.goal_reached}/{r.n}"
            out.append(f"| {r.tilt_deg:g} deg. | {r.policy} | {r.successes}/{r.n} ({100 * r.success_rate:.0f} %) | "
                       f"{_ci(r.success_ci, 100, 0)} % | {_pm(r.distance_cm)} | {_ci(r.distance_ci_cm)} | "
                       f"{_pm(r.velocity_cm_s)} | {_ci(r.velocity_ci_cm_s)} | {goal} |")
        out.append("")
    return "\n".join(out)


def write_rows_csv(rows: Sequence[TableRow], path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["object", "tilt_deg", "policy", "n", "successes", "success_rate", "success_ci_low",
                    "success_ci_high", "distance_cm_mean", "distance_cm_std", "distance_ci_low", "distance_ci_high",
                    "velocity_cm_s_mean", "velocity_cm_s_std", "velocity_ci_low", "velocity_ci_high", "goal_reached"])
        for r in rows:
            w.writerow([r.object, r.tilt_deg, r.policy, r.n, r.successes, r.success_rate, *r.success_ci,
                        *r.distance_cm, *r.distance_ci_cm, *r.velocity_cm_s, *r.velocity_ci_cm_s,
                        "" if r.goal_reached is None else r.goal_reached])


def write_rollouts_csv(rollouts: Sequence[Rollout], path) -> None:
    with open(path, "w", newline="") as f:
        names = list(asdict(rollouts[0].metrics)) if rollouts else []
        w = csv.writer(f)
        w.writerow(["source", "policy", "object", "tilt_deg", *names])
        for r in rollouts:
            d = r.metrics.as_dict()
            w.writerow([r.source, r.policy, r.object, r.tilt_deg, *(d[k] for k in names)])
