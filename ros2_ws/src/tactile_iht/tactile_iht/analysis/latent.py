"""Latent-space analysis of the estimated extrinsics z_hat (paper sec. VI-C, Fig. "latent space").

The paper embeds z_hat of all rollouts with t-SNE and observes that complete failures come with
dispersed z_hat clusters. t-SNE distances are not metric, so the dispersion is measured in z space
itself: the mean Euclidean distance of a group's z_hat samples to the group centroid, with a
bootstrap confidence interval, and correlated with success per rollout (point-biserial) and per
group (Spearman, dispersion against success rate).
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from scipy import stats

from .rollout import Rollout


def dispersion(z: np.ndarray) -> float:
    """Mean distance to the centroid. z: (N, D) -> latent units."""
    z = np.asarray(z, dtype=np.float64)
    return float(np.mean(np.linalg.norm(z - z.mean(axis=0), axis=1)))


def bootstrap_dispersion(zs: Sequence[np.ndarray], n_boot: int = 1000, ci: float = 0.95,
                         seed: int = 0) -> tuple[float, float, float]:
    """Dispersion of the pooled samples of ``zs`` (one (N_i, D) array per rollout) and its CI.

    Samples within a rollout are strongly autocorrelated (the policy runs at 20 Hz), so resampling
    single samples would understate the uncertainty. With two or more rollouts the bootstrap
    resamples whole rollouts (cluster bootstrap); with one, it resamples contiguous blocks of
    round(sqrt(N)) samples (moving-block bootstrap). Percentile interval.
    Returns (dispersion, ci_low, ci_high), latent units.
    """
    zs = [np.asarray(z, dtype=np.float64) for z in zs]
    value = dispersion(np.concatenate(zs))
    rng = np.random.default_rng(seed)
    boots = np.empty(n_boot)
    if len(zs) >= 2:
        for b in range(n_boot):
            pick = rng.integers(0, len(zs), len(zs))
            boots[b] = dispersion(np.concatenate([zs[i] for i in pick]))
    else:
        z = zs[0]
        n = len(z)
        block = max(1, int(round(np.sqrt(n))))
        n_blocks = int(np.ceil(n / block))
        offsets = np.arange(block)
        for b in range(n_boot):
            starts = rng.integers(0, n - block + 1, n_blocks)
            idx = (starts[:, None] + offsets[None, :]).ravel()[:n]
            boots[b] = dispersion(z[idx])
    alpha = (1.0 - ci) / 2.0
    lo, hi = np.quantile(boots, [alpha, 1.0 - alpha])
    return value, float(lo), float(hi)


def group_key(r: Rollout, by: Sequence[str]) -> tuple:
    """The labels of ``r`` named by ``by`` (among policy, object, tilt)."""
    return tuple(float(r.tilt) if k == "tilt" else getattr(r, k) for k in by)


def dispersion_table(rollouts: Sequence[Rollout], by: Sequence[str] = ("policy", "object", "tilt"),
                     n_boot: int = 1000, ci: float = 0.95, seed: int = 0) -> list[dict]:
    """One row per group: labels, n_rollouts, n_samples, dispersion with CI, success rate.

    ``success_rate`` counts only rollouts with a known outcome (NaN if none is known).
    """
    groups: dict = {}
    for r in rollouts:
        groups.setdefault(group_key(r, by), []).append(r)
    rows = []
    for i, (key, members) in enumerate(groups.items()):
        d, lo, hi = bootstrap_dispersion([m.z_hat for m in members], n_boot, ci, seed + i)
        known = [m.success for m in members if m.success is not None]
        row = dict(zip(by, key))
        row.update(n_rollouts=len(members), n_samples=int(sum(len(m.z_hat) for m in members)),
                   dispersion=d, ci_low=lo, ci_high=hi,
                   success_rate=float(np.mean(known)) if known else float("nan"))
        rows.append(row)
    return rows


def rollout_dispersions(rollouts: Sequence[Rollout]) -> np.ndarray:
    """(R,) dispersion of each rollout's own z_hat around its own centroid, latent units."""
    return np.array([dispersion(r.z_hat) for r in rollouts])


def success_correlation(rollouts: Sequence[Rollout], group_rows: Optional[list[dict]] = None) -> list[dict]:
    """Correlation of dispersion with success, as rows (name, statistic, value, p_value, n, note).

    - per rollout: point-biserial r between each rollout's dispersion and its success (0/1);
    - per group (if ``group_rows`` from :func:`dispersion_table`): Spearman rho between the group
      dispersion and its success rate.
    A negative value means dispersed z_hat goes with failure (the paper's finding). Undefined
    cases (fewer than 3 points, or no variation in either variable) give NaN with a note.
    """
    known = [r for r in rollouts if r.success is not None]
    out = []
    x = rollout_dispersions(known) if known else np.array([])
    y = np.array([float(r.success) for r in known])
    out.append(_corr("rollout dispersion vs success", "point-biserial r", x, y, stats.pointbiserialr))
    if group_rows is not None:
        g = [row for row in group_rows if np.isfinite(row["success_rate"])]
        gx = np.array([row["dispersion"] for row in g])
        gy = np.array([row["success_rate"] for row in g])
        out.append(_corr("group dispersion vs success rate", "Spearman rho", gx, gy, stats.spearmanr))
    return out


def _corr(name, statistic, x, y, fn) -> dict:
    row = {"name": name, "statistic": statistic, "value": float("nan"), "p_value": float("nan"),
           "n": int(len(x)), "note": ""}
    if len(x) < 3:
        row["note"] = f"needs at least 3 points with a known outcome, has {len(x)}"
    elif np.ptp(y) == 0:
        row["note"] = "all outcomes are equal (no variation in success)"
    elif np.ptp(x) == 0:
        row["note"] = "all dispersions are equal"
    else:
        res = fn(x, y)
        row["value"], row["p_value"] = float(res[0]), float(res[1])
    return row


def tsne_embedding(rollouts: Sequence[Rollout], max_points: int = 3000, perplexity: float = 30.0,
                   seed: int = 0, threads: Optional[int] = 1) -> tuple[np.ndarray, np.ndarray]:
    """2-D t-SNE of z_hat from all rollouts.

    Each rollout contributes at most max_points / R evenly spaced samples (deterministic, and no
    rollout dominates by length). Perplexity is capped at (N - 1) / 3 so small sets still embed.
    threads: OpenMP threads for sklearn's Barnes-Hut gradient (None: sklearn's default). One by
    default: on a shared machine with busy cores, two threads measured 12x slower than one
    (OpenMP waits at every iteration's barrier for a descheduled thread).
    Returns (Y (N, 2) embedding, owner (N,) index into ``rollouts``).
    """
    from sklearn.manifold import TSNE  # imported here: it costs about 1 s
    from threadpoolctl import threadpool_limits

    per = max(2, max_points // max(1, len(rollouts)))
    zs, owner = [], []
    for i, r in enumerate(rollouts):
        idx = np.unique(np.linspace(0, len(r.z_hat) - 1, min(per, len(r.z_hat))).round().astype(int))
        zs.append(np.asarray(r.z_hat, dtype=np.float64)[idx])
        owner.append(np.full(len(idx), i))
    z = np.concatenate(zs)
    owner = np.concatenate(owner)
    if len(z) < 4:
        raise ValueError(f"t-SNE needs at least 4 z_hat samples in all, got {len(z)}")
    perp = float(min(perplexity, (len(z) - 1) / 3.0))
    with threadpool_limits(limits=threads, user_api="openmp"):
        y = TSNE(n_components=2, perplexity=perp, init="pca", random_state=seed).fit_transform(z)
    return y, owner
