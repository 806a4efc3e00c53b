"""Training curves (PNG) and scalar CSVs from run directories into training/results/.

    python -m training.plot_curves --runs training/runs --out training/results
"""
from __future__ import annotations

import argparse
import csv
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

TEACHER_KEYS = ["episode/disp", "episode/max_disp", "episode/reached", "episode/dropped", "episode/return",
                "episode/overshoot", "episode/max_speed",
                "charts/SPS", "losses/approx_kl", "losses/explained_variance"]
STUDENT_KEYS = ["losses/loss_z", "losses/loss_a", "eval/r2_z", "eval/dropped", "episode/disp", "episode/reached",
                "episode/dropped", "charts/SPS"]


def read(path: Path) -> dict[str, list[float]]:
    rows = list(csv.DictReader(open(path)))
    cols: dict[str, list] = {}
    for r in rows:
        for k, v in r.items():
            cols.setdefault(k, []).append(float(v) if v not in ("", None) else float("nan"))
    return cols


def plot_run(name: str, csv_path: Path, out: Path, keys: list[str]) -> Path:
    c = read(csv_path)
    ks = [k for k in keys if k in c]
    fig, axes = plt.subplots(2, (len(ks) + 1) // 2, figsize=(4 * ((len(ks) + 1) // 2), 6.5), squeeze=False)
    for ax, k in zip(axes.flat, ks):
        pts = [(s / 1e6, v) for s, v in zip(c["step"], c[k]) if v == v]   # rows without this tag are NaN
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="." if len(pts) < 30 else None)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("control steps (M)", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(name)
    fig.tight_layout()
    p = out / f"{name}_curves.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    shutil.copy(csv_path, out / f"{name}_scalars.csv")
    return p


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=Path, default=Path("training/runs"))
    ap.add_argument("--out", type=Path, default=Path("training/results"))
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    for d in sorted(a.runs.iterdir()):
        if (d / "scalars.csv").exists():
            print(plot_run(d.name, d / "scalars.csv", a.out, TEACHER_KEYS if d.name == "teacher" else STUDENT_KEYS))


if __name__ == "__main__":
    main()
