"""Evaluate recorded rollouts: one bag = one rollout. Labels (policy, object, tilt_deg, goal)
come from the bag's metadata custom_data (the recorder's ``labels`` parameter) unless given."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .. import constants as C
from ..io import Bag, BagError, read_bag
from . import plots
from .metrics import translation_metrics
from .table import Rollout


@dataclass
class BagEvaluation:
    rollout: Rollout
    t: np.ndarray
    """Pose sample times since the first pose, (N,) s."""
    displacement_m: np.ndarray
    """Displacement along the translation axis, (N,) m."""
    problems: list[str] = field(default_factory=list)
    plots: list[Path] = field(default_factory=list)
    bag: Bag | None = None
    """The bag as read (every decoded topic), for checks beyond the metrics."""


def _goal_from(text: str | None) -> np.ndarray | None:
    if text is None or str(text).strip() == "":
        return None
    vals = [float(v) for v in str(text).replace(",", " ").split()]
    if len(vals) != 3:
        raise ValueError(f"goal must be three numbers 'x y z' (m, world), got {text!r}")
    return np.asarray(vals)


def evaluate_bag(path, *, policy: str | None = None, object_name: str | None = None, tilt_deg: float | None = None,
                 goal: Sequence[float] | str | None = None, axis=(0.0, 1.0, 0.0), time_limit_s: float = 120.0,
                 success_threshold_m: float = 0.0, plots_dir=None, progress: bool = False,
                 start_s: float | None = None, end_s: float | None = None) -> BagEvaluation:
    """Metrics (and, with plots_dir, PNG plots) of one bag. Raises BagError subclasses for bags
    without a usable /object/pose. progress: a tqdm bar while reading the bag. start_s, end_s:
    the window of pose stamps (s, the bag's clock) the metrics and the displacement are taken
    over, e.g. an episode from the policy's first action; None = from the first / to the last pose."""
    bag: Bag = read_bag(path, require=[C.TOPIC_OBJECT_POSE], progress=progress)
    problems = list(bag.problems)
    pose = bag.pose()
    if len(pose) == 0:
        raise BagError(f"bag {path}: {C.TOPIC_OBJECT_POSE} has no readable message (needed for the metrics)")
    if pose.frame_id != C.FRAME_WORLD:
        raise BagError(f"bag {path}: {C.TOPIC_OBJECT_POSE} is in frame {pose.frame_id!r}, expected {C.FRAME_WORLD!r}")
    stamps = pose.stamp
    if np.all(pose.stamp_ns == pose.stamp_ns[0]) and len(pose) > 1:
        problems.append(f"{C.TOPIC_OBJECT_POSE}: header stamps are all equal; using receive times")
        stamps = pose.recv
    order = np.argsort(stamps, kind="stable")
    t_abs, p = stamps[order], pose.position[order]
    if start_s is not None or end_s is not None:
        lo = -np.inf if start_s is None else float(start_s) - 1e-9
        hi = np.inf if end_s is None else float(end_s) + 1e-9
        keep = (t_abs >= lo) & (t_abs <= hi)
        if not keep.any():
            raise BagError(f"bag {path}: no {C.TOPIC_OBJECT_POSE} stamped in [{start_s}, {end_s}] s "
                           f"(the bag's poses span {t_abs[0]:.3f} to {t_abs[-1]:.3f} s)")
        t_abs, p = t_abs[keep], p[keep]
    labels = bag.labels
    if goal is None:
        g = _goal_from(labels.get("goal"))
    elif isinstance(goal, str):
        g = _goal_from(goal)
    else:
        g = _goal_from(" ".join(str(float(v)) for v in goal))
    m = translation_metrics(t_abs, p, axis=axis, time_limit_s=time_limit_s, success_threshold_m=success_threshold_m,
                            goal=g)
    tilt = tilt_deg if tilt_deg is not None else float(labels.get("tilt_deg", "nan") or "nan")
    rollout = Rollout(policy=policy or labels.get("policy", "unknown"),
                      object=object_name or labels.get("object", "unknown"),
                      tilt_deg=tilt, metrics=m, source=str(path))
    ax = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    t0 = t_abs[0]
    ev = BagEvaluation(rollout, t_abs - t0, (p - p[0]) @ ax, problems, bag=bag)
    if plots_dir is not None:
        ev.plots = _plots(bag, ev, Path(plots_dir), t0, time_limit_s)
    return ev


def _plots(bag: Bag, ev: BagEvaluation, out: Path, t0: float, time_limit_s: float) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    made = []
    f = out / "displacement.png"
    plots.plot_displacement(f, [(Path(ev.rollout.source).name, ev.t, ev.displacement_m)],
                            time_limit_s if ev.t[-1] >= time_limit_s else None)
    made.append(f)
    if C.TOPIC_RESKIN_TACTILE in bag and len(bag.cloud(C.TOPIC_RESKIN_TACTILE)):
        c = bag.cloud(C.TOPIC_RESKIN_TACTILE)
        f = out / "tactile_raster.png"
        plots.plot_tactile_raster(f, c.stamp - t0, c.field("sx", "sy", "sz"), title="/reskin/tactile")
        made.append(f)
    elif C.TOPIC_RESKIN_RAW in bag and len(bag.cloud(C.TOPIC_RESKIN_RAW)):
        c = bag.cloud(C.TOPIC_RESKIN_RAW)
        f = out / "tactile_raster.png"
        plots.plot_tactile_raster(f, c.stamp - t0, c.field("bx", "by", "bz"), axes=("bx", "by", "bz"),
                                  title="/reskin/raw (each axis scaled)", signed_unit=False)
        made.append(f)
    if C.TOPIC_JOINT_STATES in bag and len(bag.joints()):
        js = bag.joints()
        cmd = bag.joints(C.TOPIC_JOINT_CMD) if C.TOPIC_JOINT_CMD in bag else None
        f = out / "joints.png"
        plots.plot_joints(f, js.stamp - t0, js.position, None if cmd is None else cmd.stamp - t0,
                          None if cmd is None else cmd.position)
        made.append(f)
    return made
