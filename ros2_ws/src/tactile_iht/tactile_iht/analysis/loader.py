"""Recordings -> :class:`Rollout` arrays, and the manifest that labels them.

A recording is a rosbag2 directory (MCAP storage, as the project's recorder writes) or a bare
``.mcap`` file, read with :mod:`tactile_iht.io`, with
``/allegro/joint_states`` and ``/policy/extrinsics`` (sensor_msgs/JointState; z_hat in
``position`` under the names z_0..z_7) and, for the outcome, ``/object/pose``
(geometry_msgs/PoseStamped). JointState columns are read by name, so recordings (or messages)
with different joint orders give the same CAN-order arrays. Message times are the header stamps
(sim time in simulation), falling back to the bag's receive time when a stamp is zero.

A manifest entry may also be an ``.npz`` written by :func:`.rollout.save_rollout` (the simulation
evaluation's rollouts, no ROS involved).

Manifest (YAML or CSV), one entry per recording; relative paths are relative to the manifest::

    rollouts:                       # or a bare list
      - {path: bags/s3_hammer_0, policy: S3-Axis, object: hammer, tilt: 20}
      - {path: bags/p_bottle_3, policy: Proprio-Only, object: bottle, tilt: 5, success: false}

``policy``/``object``/``tilt`` default to the bag's metadata ``custom_data`` (keys policy, object,
tilt or tilt_deg); ``success`` overrides the outcome computed from ``/object/pose``.
"""
from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Optional

import numpy as np
import yaml

from tactile_iht.constants import (EXTRINSICS_NAMES, JOINT_NAMES, POLICY_HZ, TOPIC_JOINT_STATES,
                                   TOPIC_OBJECT_POSE, TOPIC_POLICY_EXTRINSICS)

from .rollout import InputError, Rollout, load_rollout_npz


@dataclasses.dataclass
class ManifestEntry:
    """One manifest line: where a recording is and how it is labelled (None: from the bag)."""

    path: Path
    policy: Optional[str] = None
    object: Optional[str] = None
    tilt: Optional[float] = None
    success: Optional[bool] = None


@dataclasses.dataclass
class OutcomeConfig:
    """How the outcome is computed from /object/pose (paper: > 0 mm within 120 s), with the
    evaluation's metric (:func:`tactile_iht.eval.translation_metrics`, which also ends a rollout
    when the object drops)."""

    axis: tuple = (0.0, 1.0, 0.0)
    """Desired translation direction in the pose frame (world +y in this project's scene)."""
    horizon_s: float = 120.0
    """Only poses within this time of the first one count, s."""
    threshold_m: float = 0.0
    """Success if the maximum translation along ``axis`` exceeds this, m."""


_TRUE = {"true", "yes", "1", "success", "y"}
_FALSE = {"false", "no", "0", "failure", "n"}


def _parse_bool(value, where: str) -> Optional[bool]:
    if value is None or value == "":
        return None
    if isinstance(value, bool):
        return value
    s = str(value).strip().lower()
    if s in _TRUE:
        return True
    if s in _FALSE:
        return False
    raise InputError(f"{where}: success must be true/false, got {value!r}")


def load_manifest(path: str | Path) -> list[ManifestEntry]:
    """Read a YAML (list, or mapping with ``rollouts``) or CSV (header: path,policy,object,tilt[,success])."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"manifest {path} does not exist")
    if path.suffix.lower() == ".csv":
        with open(path, newline="") as f:
            items = [{k.strip(): (v.strip() if isinstance(v, str) else v) for k, v in row.items() if k}
                     for row in csv.DictReader(f)]
    else:
        data = yaml.safe_load(path.read_text())
        items = data.get("rollouts") if isinstance(data, dict) else data
    if not isinstance(items, list) or not items:
        raise InputError(f"manifest {path}: expected a non-empty list of entries (or 'rollouts:' list) "
                         "with keys path, policy, object, tilt[, success]")
    entries = []
    for i, item in enumerate(items):
        where = f"manifest {path} entry {i + 1}"
        if isinstance(item, str):
            item = {"path": item}
        if not isinstance(item, dict) or not item.get("path"):
            raise InputError(f"{where}: needs a 'path' (got {item!r})")
        unknown = set(item) - {"path", "policy", "object", "tilt", "success"}
        if unknown:
            raise InputError(f"{where}: unknown keys {sorted(unknown)}; allowed: path, policy, object, tilt, success")
        p = Path(str(item["path"])).expanduser()
        tilt = item.get("tilt")
        try:
            tilt = None if tilt in (None, "") else float(tilt)
        except ValueError:
            raise InputError(f"{where}: tilt must be a number of degrees, got {tilt!r}") from None
        entries.append(ManifestEntry(
            path=p if p.is_absolute() else (path.parent / p),
            policy=None if item.get("policy") in (None, "") else str(item["policy"]),
            object=None if item.get("object") in (None, "") else str(item["object"]),
            tilt=tilt, success=_parse_bool(item.get("success"), where)))
    return entries


def _times(series) -> np.ndarray:
    """(N,) s: header stamps, or the receive time where a stamp is zero (a publisher without clock)."""
    stamp, recv = series.stamp, series.recv
    return np.where(series.stamp_ns > 0, stamp, recv)


def _increasing(t: np.ndarray, what: str, notes: list) -> np.ndarray:
    """Mask of samples later than everything before them. A repeated or backward stamp (a
    restarted clock, a duplicated message) would break the derivative and the interpolation."""
    keep = np.concatenate([[True], t[1:] > np.maximum.accumulate(t)[:-1]]) if len(t) else np.zeros(0, bool)
    if not np.all(keep):
        notes.append(f"{what}: dropped {int(np.sum(~keep))} message(s) with non-increasing stamps")
    return keep


def _joint_arrays(series, names: tuple[str, ...], what: str, notes: list, problems: list):
    """A JointSeries read by name -> (t (N,), position (N, len(names)), velocity or None).

    Raises :class:`InputError` naming the joints no message carried (the reader leaves NaN there).
    """
    pos = series.position
    absent = [n for k, n in enumerate(names) if pos.shape[0] and np.all(np.isnan(pos[:, k]))]
    if absent or len(series) == 0:
        # The reader's remarks name what the messages carried instead (its list of the names it
        # reads repeats ours: cut it).
        why = "; ".join(p.split("; reading")[0] for p in problems)
        head = f"{what}: missing names {absent}" if absent else f"{what}: no usable message"
        raise InputError(head + f" (expected {names[0]}..{names[-1]})" + (f"; reader: {why}" if why else ""))
    bad = np.any(np.isnan(pos), axis=1)
    if np.any(bad):
        notes.append(f"{what}: dropped {int(bad.sum())} message(s) lacking some of the names")
    t = _times(series)[~bad]
    pos = pos[~bad]
    vel = series.velocity[~bad] if series.velocity.shape == series.position.shape else None
    if vel is not None and np.any(np.isnan(vel)):
        vel = None  # some messages without velocity: derive it from the positions instead
    keep = _increasing(t, what, notes)
    return t[keep], pos[keep], None if vel is None else vel[keep]


def load_rollout(entry: ManifestEntry, outcome: OutcomeConfig = OutcomeConfig(),
                 trim: bool = True) -> tuple[Rollout, list[str]]:
    """Build one :class:`Rollout` from a recording (read with :func:`tactile_iht.io.read_bag`).

    trim: keep joint states and object poses only while the policy ran, i.e. from the first to
    one policy step after the last z_hat message (policy_node publishes z_hat only once its
    start-up ramp is done), so the grasp and the ramp count neither as gait nor as translation.
    Without z_hat the whole recording is used.

    Missing parts do not raise: the array stays ``None``, ``Rollout.absent`` and the returned
    problem list say why (the analysis that needs it then skips this rollout with that reason). Raises :class:`InputError`
    only when the recording cannot be opened at all or has no policy label.
    """
    from tactile_iht.io import BagError, read_bag

    path = Path(entry.path)
    if path.suffix == ".npz":
        return _npz_rollout(entry)
    topics = (TOPIC_JOINT_STATES, TOPIC_POLICY_EXTRINSICS, TOPIC_OBJECT_POSE)
    try:
        bag = read_bag(path, topics=topics)
    except BagError as e:
        raise InputError(f"{path}: cannot read the recording: {e}") from None
    custom = bag.labels
    policy = entry.policy or custom.get("policy")
    if not policy:
        raise InputError(f"{path}: no policy label (give 'policy' in the manifest or in the bag's custom_data)")
    try:
        tilt = entry.tilt if entry.tilt is not None else float(custom.get("tilt", custom.get("tilt_deg", 0.0)))
    except ValueError:
        raise InputError(f"{path}: custom_data tilt {custom.get('tilt', custom.get('tilt_deg'))!r} "
                         "is not a number of degrees") from None
    r = Rollout(name=str(path), policy=str(policy), object=entry.object or custom.get("object", ""),
                tilt=float(tilt))
    problems = []
    if bag.partial:
        r.notes.append("damaged recording: read up to the damage (" + "; ".join(
            p for p in bag.problems if p.startswith("partial:")) + ")")

    def topic_problems(topic):
        return [p for p in bag.problems if p.startswith(topic)]

    for topic, names, key, what in ((TOPIC_JOINT_STATES, JOINT_NAMES, "joint_states", "joint states"),
                                    (TOPIC_POLICY_EXTRINSICS, EXTRINSICS_NAMES, "z_hat", "estimated extrinsics z_hat")):
        if topic not in bag or len(bag[topic]) == 0:
            extra = topic_problems(topic)
            r.absent[key] = f"{path}: no {what} on {topic}" + (f" ({'; '.join(extra)})" if extra else "")
            problems.append(r.absent[key])
            continue
        try:
            t, pos, vel = _joint_arrays(bag.joints(topic), names, f"{path} {topic}", r.notes, topic_problems(topic))
        except InputError as e:
            r.absent[key] = str(e)
            problems.append(r.absent[key])
            continue
        if topic == TOPIC_JOINT_STATES:
            r.t, r.q, r.qdot = t, pos, vel
        else:
            r.t_z, r.z_hat = t, pos
    window = None
    if trim and r.t_z is not None:
        window = (r.t_z[0], r.t_z[-1] + 1.0 / POLICY_HZ)
        if r.t is not None:
            inside = (r.t >= window[0]) & (r.t <= window[1])
            r.t, r.q = r.t[inside], r.q[inside]
            r.qdot = None if r.qdot is None else r.qdot[inside]
            if len(r.t) < 3:
                r.absent["joint_states"] = (f"{path}: only {len(r.t)} joint states while the policy ran "
                                            f"({window[0]:.2f}..{window[1]:.2f} s)")
                problems.append(r.absent["joint_states"])
                r.t = r.q = r.qdot = None
    have_pose = TOPIC_OBJECT_POSE in bag and len(bag[TOPIC_OBJECT_POSE]) > 0
    pose_error = ""
    if have_pose:
        from tactile_iht.eval import translation_metrics
        ps = bag.pose()
        t = _times(ps)
        keep = _increasing(t, f"{path} {TOPIC_OBJECT_POSE}", r.notes)
        if window is not None:
            keep &= (t >= window[0]) & (t <= window[1])
        try:
            m = translation_metrics(t[keep], ps.position[keep], axis=outcome.axis, time_limit_s=outcome.horizon_s,
                                    success_threshold_m=outcome.threshold_m)
            r.success, r.distance = m.success, m.max_distance_m
        except ValueError as e:
            pose_error = f"{path}: {TOPIC_OBJECT_POSE} gives no outcome ({e}) and the manifest no 'success'"
    if entry.success is not None:
        r.success = entry.success
    elif pose_error:
        problems.append(pose_error)
    elif not have_pose:
        problems.append(f"{path}: no {TOPIC_OBJECT_POSE} and no 'success' in the manifest: outcome unknown")
    return r, problems


def _npz_rollout(entry: ManifestEntry) -> tuple[Rollout, list[str]]:
    """A simulated rollout saved with :func:`.rollout.save_rollout`; manifest labels win."""
    r = load_rollout_npz(entry.path)
    for k in ("policy", "object", "tilt", "success"):
        if getattr(entry, k) is not None:
            setattr(r, k, getattr(entry, k))
    problems = [] if r.success is not None else [f"{entry.path}: no outcome in the file or the manifest"]
    return r, problems
