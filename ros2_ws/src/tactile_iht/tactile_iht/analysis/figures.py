"""Paper-style figures: the z_hat t-SNE, the dispersion per group, the phase portraits."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from tactile_iht.constants import FINGERS, JOINT_NAMES

from .gait import Sections
from .rollout import Rollout


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")  # files only: no display on robots' log machines or CI
    import matplotlib.pyplot as plt
    plt.rcParams.update({"font.size": 9, "axes.titlesize": 9, "axes.labelsize": 9,
                         "legend.fontsize": 8, "savefig.dpi": 200})
    return plt


def _group_label(r: Rollout) -> str:
    return f"{r.object} {r.tilt:g}°" if r.object else f"{r.tilt:g}°"


def plot_tsne(y: np.ndarray, owner: np.ndarray, rollouts: Sequence[Rollout], path: Path) -> None:
    """Two panels of the same embedding: coloured by policy, and by outcome; marker = object/tilt.

    y: (N, 2) t-SNE coordinates; owner: (N,) index into ``rollouts``.
    """
    plt = _pyplot()
    from matplotlib.lines import Line2D

    policies = list(dict.fromkeys(r.policy for r in rollouts))
    groups = list(dict.fromkeys(_group_label(r) for r in rollouts))
    markers = "osD^vP*Xh<>"
    cmap = plt.get_cmap("tab10")
    outcome = {True: ("success", "#2a9d3a"), False: ("failure", "#d62728"), None: ("unknown", "#8c8c8c")}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    for panel, ax in enumerate(axes):
        for i, r in enumerate(rollouts):
            sel = owner == i
            color = cmap(policies.index(r.policy) % 10) if panel == 0 else outcome[r.success][1]
            ax.scatter(y[sel, 0], y[sel, 1], s=6, color=color, alpha=0.6, linewidths=0,
                       marker=markers[groups.index(_group_label(r)) % len(markers)])
        ax.set_xlabel("t-SNE 1 (a.u.)")
        ax.set_ylabel("t-SNE 2 (a.u.)")
        if panel == 0:
            ax.set_title("$\\hat z_t$ of all rollouts, coloured by policy")
            names = [(p, cmap(k % 10)) for k, p in enumerate(policies)]
        else:
            ax.set_title("$\\hat z_t$ of all rollouts, coloured by outcome")
            names = [outcome[k] for k in (True, False, None) if any(r.success is k for r in rollouts)]
        colours = [Line2D([], [], ls="", marker="o", color=c, label=n) for n, c in names]
        first = ax.legend(handles=colours, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False,
                          title="policy" if panel == 0 else "outcome")
        if len(groups) > 1:
            ax.add_artist(first)
            shapes = [Line2D([], [], ls="", marker=markers[k % len(markers)], color="0.4", label=g)
                      for k, g in enumerate(groups)]
            ax.legend(handles=shapes, loc="lower left", bbox_to_anchor=(1.0, 0.0), frameon=False,
                      title="object, tilt")
    fig.savefig(path)
    plt.close(fig)


def plot_dispersion(rows: Sequence[dict], path: Path) -> None:
    """Bar chart of the group dispersion with its confidence interval, bars coloured by success rate."""
    plt = _pyplot()
    labels = [f"{r['policy']}\n{r.get('object', '')} {r.get('tilt', 0.0):g}°" for r in rows]
    d = np.array([r["dispersion"] for r in rows])
    err = np.array([[r["dispersion"] - r["ci_low"] for r in rows], [r["ci_high"] - r["dispersion"] for r in rows]])
    rate = np.array([r["success_rate"] for r in rows])
    cmap = plt.get_cmap("RdYlGn")
    colors = [cmap(x) if np.isfinite(x) else "#8c8c8c" for x in rate]
    fig, ax = plt.subplots(figsize=(max(5.0, 0.8 * len(rows) + 2.0), 4.0), constrained_layout=True)
    ax.bar(np.arange(len(rows)), d, yerr=err, color=colors, capsize=3, edgecolor="k", linewidth=0.5)
    ax.set_xticks(np.arange(len(rows)), labels, rotation=45, ha="right")
    ax.set_ylabel("$\\hat z_t$ dispersion (latent units)")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, 1))
    fig.colorbar(sm, ax=ax, label="success rate")
    ax.set_title("Mean distance of $\\hat z_t$ to its group centroid\n(error bars: bootstrap CI)")
    fig.savefig(path)
    plt.close(fig)


def plot_phase_portraits(pairs: Sequence[tuple[Rollout, Sections]], path: Path,
                         direction: str = "down") -> None:
    """Phase portraits (q, q_dot) of all 16 joints, one block of 4 x 4 panels per rollout.

    pairs: (rollout, sections) of different policies (normally two), shown side by side. Rows =
    fingers, columns = the finger's joints; the section q_dot = 0 is drawn, its counted crossings
    marked, and each panel's title gives the spread of those crossings.
    """
    plt = _pyplot()
    n = len(pairs)
    # A fixed grid (not constrained_layout, which costs seconds for 32 panels), with a narrow
    # spacer column between the policies' blocks.
    ratios = sum(([1.0] * 4 + [0.3] for _ in range(n)), [])[:-1]
    fig = plt.figure(figsize=(2.3 * 4 * n + 0.7 * (n - 1), 8.6))
    gs = fig.add_gridspec(4, len(ratios), width_ratios=ratios, left=0.06, right=0.99, top=0.9, bottom=0.1,
                          wspace=0.38, hspace=0.45)
    arrow = "↓" if direction == "down" else "↑"
    handles = []
    for b, (r, s) in enumerate(pairs):
        q = np.asarray(r.q)
        for j in range(16):
            ax = fig.add_subplot(gs[j // 4, 5 * b + j % 4])
            line, = ax.plot(q[:, j], s.qdot[:, j], lw=0.5, color=f"C{b}", alpha=0.8,
                            label=f"trajectory, {r.policy}")
            sec = ax.axhline(0.0, color="k", lw=0.8, ls="--", label=f"Poincaré section $\\dot q = 0$ ({arrow})")
            pts = ax.scatter(s.points[j], np.zeros_like(s.points[j]), s=12, color="#d62728", zorder=3,
                             label="section crossings")
            sd = s.std[j]
            ax.set_title(f"{JOINT_NAMES[j]}: σ = {sd * 1e3:.1f} mrad" if np.isfinite(sd) else
                         f"{JOINT_NAMES[j]}: σ = n/a", fontsize=8)
            if j // 4 == 3:
                ax.set_xlabel("q (rad)")
            if j % 4 == 0:
                ax.set_ylabel(f"{FINGERS[j // 4]}\n$\\dot q$ (rad/s)")
            ax.tick_params(labelsize=7)
        handles.append(line)
        x0 = gs[0, 5 * b].get_position(fig).x0
        where = "/".join(Path(r.name).parts[-2:])  # a bag directory is often .../<run>/bag
        fig.text(x0, 0.955, f"{r.policy}  ({r.object} {r.tilt:g}°, {where})",
                 fontsize=11, fontweight="bold")
    fig.legend(handles=handles + [sec, pts], loc="lower center", ncol=len(handles) + 2, frameon=False)
    fig.savefig(path, dpi=150)
    plt.close(fig)
