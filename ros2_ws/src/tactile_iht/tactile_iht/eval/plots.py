"""Evaluation plots as PNG files (matplotlib, Agg): object displacement over time, the tactile
raster (16 taxels x 3 axes over time) and joint traces (state and command per joint)."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .. import constants as C


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def plot_displacement(path, curves: Sequence[tuple[str, np.ndarray, np.ndarray]], time_limit_s: float | None = None,
                      title: str = "Object displacement along the translation axis") -> None:
    """curves: (label, t (N,) s since start, displacement (N,) m). Plotted in cm."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4), dpi=100)
    for label, t, d in curves:
        ax.plot(t, 100 * np.asarray(d), label=label, lw=1.2)
    if time_limit_s is not None:
        ax.axvline(time_limit_s, color="k", ls="--", lw=0.8, label="time limit")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("displacement (cm)")
    ax.set_title(title)
    if curves and len(curves) <= 12:
        ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_tactile_raster(path, t: np.ndarray, values: np.ndarray, axes: Sequence[str] = ("sx", "sy", "sz"),
                        title: str = "Tactile raster", signed_unit: bool = True) -> None:
    """values: (N, 16, 3) per taxel and axis over time t (N,) s. Rows: taxel k axis a (48 rows,
    taxel-major). signed_unit: the ternary/binary signals in [-1, 1] on a fixed scale; else each
    axis is scaled to its largest magnitude (raw field in tesla)."""
    plt = _plt()
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 3 or v.shape[1:] != (C.NUM_TAXELS, 3):
        raise ValueError(f"values must have shape (N, {C.NUM_TAXELS}, 3), got {v.shape}")
    if not signed_unit:
        scale = np.nanmax(np.abs(v - np.nanmedian(v, axis=0)), axis=(0, 1))
        v = (v - np.nanmedian(v, axis=0)) / np.where(scale > 0, scale, 1.0)
    img = v.reshape(v.shape[0], -1).T  # (48, N)
    fig, ax = plt.subplots(figsize=(10, 6), dpi=100)
    t = np.asarray(t, dtype=np.float64)
    extent = (t[0], t[-1], img.shape[0] - 0.5, -0.5) if t.size > 1 else None
    im = ax.imshow(img, aspect="auto", interpolation="nearest", cmap="bwr", vmin=-1, vmax=1, extent=extent)
    ax.set_yticks(np.arange(0, 48, 3) + 1)
    ax.set_yticklabels([f"taxel {k}" for k in range(C.NUM_TAXELS)], fontsize=6)
    for k in range(1, C.NUM_TAXELS):
        ax.axhline(3 * k - 0.5, color="0.7", lw=0.3)
    ax.set_xlabel("time (s)")
    ax.set_title(f"{title} (rows per taxel: {', '.join(axes)})")
    fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_joints(path, t: np.ndarray, position: np.ndarray, t_cmd: np.ndarray | None = None,
                target: np.ndarray | None = None, names: Sequence[str] = C.JOINT_NAMES) -> None:
    """Joint traces, one panel per joint (4 x 4, CAN order): position (N, 16) rad over t (N,) s
    and, when given, the commanded targets (M, 16) at t_cmd (M,), in degrees."""
    plt = _plt()
    fig, axs = plt.subplots(4, 4, figsize=(12, 8), dpi=90, sharex=True)
    for j, ax in enumerate(axs.flat):
        ax.plot(t, np.rad2deg(position[:, j]), lw=0.8, label="state")
        if target is not None and t_cmd is not None and len(t_cmd):
            ax.step(t_cmd, np.rad2deg(target[:, j]), where="post", lw=0.8, label="target")
        ax.set_title(f"{names[j]} ({C.FINGER_OF_JOINT[j]})", fontsize=8)
        ax.tick_params(labelsize=6)
    axs[0, 0].legend(fontsize=6)
    for ax in axs[-1]:
        ax.set_xlabel("time (s)", fontsize=7)
    fig.supylabel("deg")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
