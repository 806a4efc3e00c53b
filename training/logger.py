"""Scalars to TensorBoard and to a CSV (one row per log step, columns grow as tags appear)."""
from __future__ import annotations

import csv
import time
from collections import deque
from pathlib import Path

import numpy as np


class ScalarLogger:
    def __init__(self, out_dir: Path, tensorboard: bool = True):
        self.out = Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.out / "scalars.csv"
        self.rows: list[dict] = []
        if self.csv_path.exists():   # resume: keep earlier rows
            with open(self.csv_path) as f:
                self.rows = [dict(r) for r in csv.DictReader(f)]
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
                self.tb = SummaryWriter(str(self.out / "tb"))
            except Exception:  # noqa: BLE001 (tensorboard missing or broken: CSV still works)
                self.tb = None

    def log(self, step: int, scalars: dict[str, float]) -> None:
        row = {"step": step, "time": time.time(), **{k: float(v) for k, v in scalars.items()}}
        self.rows.append(row)
        if self.tb is not None:
            for k, v in scalars.items():
                self.tb.add_scalar(k, float(v), step)
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        tmp = self.csv_path.with_suffix(".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.rows)
        tmp.replace(self.csv_path)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


class EpisodeStats:
    """Rolling window over finished episodes (env info["episode"] dicts)."""

    def __init__(self, window: int = 256):
        self.buf: dict[str, deque] = {}
        self.window = window
        self.count = 0

    def add(self, ep: dict | None) -> None:
        if not ep:
            return
        n = len(ep["ids"])
        self.count += n
        for k, v in ep.items():
            if k == "ids":
                continue
            self.buf.setdefault(k, deque(maxlen=self.window)).extend(np.asarray(v, np.float64).tolist())

    def summary(self) -> dict[str, float]:
        out = {}
        for k, v in self.buf.items():
            if v:
                out[f"episode/{k}"] = float(np.mean(v))
        if "disp" in self.buf and self.buf["disp"]:
            d = np.array(self.buf["disp"])
            dr = np.array(self.buf["dropped"])
            out["episode/success"] = float(np.mean((d > 0) & (dr == 0)))
        return out
