"""Recordings -> :class:`Rollout` arrays, and the manifest that labels them.

A recording is a rosbag2 directory (MCAP or sqlite3) or a bare ``.mcap`` file with
``/allegro/joint_states`` and ``/policy/extrinsics`` (sensor_msgs/JointState; z_hat in
``position`` under the names z_0..z_7) and, for the outcome, ``/object/pose``
(geometry_msgs/PoseStamped). Message times are the header stamps (sim time in simulation),
falling back to the bag's receive time when a stamp is zero.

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

from tactile_iht.constants import (EXTRINSICS_NAMES, JOINT_NAMES, TOPIC_JOINT_STATES, TOPIC_OBJECT_POSE,
                                   TOPIC_POLICY_EXTRINSICS)

from .rollout import InputError, Rollout, outcome_from_positions, reorder_joints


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
    """How the outcome is computed from /object/pose (paper: > 0 mm within 120 s)."""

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


def read_topics(path: Path, topics: tuple[str, ...]) -> tuple[dict[str, list], dict]:
    """All messages of ``topics`` in a recording, and the bag's custom_data.

    Returns ({topic: [(time_s, msg), ...]}, custom_data). time_s: header stamp, or the receive
    time when the stamp is zero. The one place that touches the bag format (rosbags AnyReader).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list] = {t: [] for t in topics}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, log_ns, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            st = getattr(getattr(msg, "header", None), "stamp", None)
            stamp = st.sec + st.nanosec * 1e-9 if st is not None else 0.0
            out[conn.topic].append((stamp if stamp > 0 else log_ns * 1e-9, msg))
    custom = {}
    meta = path / "metadata.yaml" if path.is_dir() else None
    if meta is not None and meta.is_file():
        info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
        custom = info.get("custom_data") or {}
    return out, custom


def _joint_arrays(msgs: list, names: tuple[str, ...], what: str, notes: list):
    """JointState messages -> (t (N,), position (N, len(names)), velocity or None), by name."""
    t, pos, vel = [], [], []
    first_order, changed, vel_ok = None, False, True
    for i, (ts, m) in enumerate(msgs):
        mnames = list(m.name)
        p = np.asarray(m.position, dtype=np.float64)
        if len(p) != len(mnames):
            raise InputError(f"{what}: message {i} has {len(mnames)} names but {len(p)} positions")
        if first_order is None:
            first_order = mnames
        elif mnames != first_order:
            changed = True
        if mnames != list(names):
            p = _reorder(p, mnames, names, f"{what} message {i}")
        v = np.asarray(m.velocity, dtype=np.float64)
        if len(v) == len(mnames) and vel_ok:
            vel.append(v if mnames == list(names) else _reorder(v, mnames, names, what))
        else:
            vel_ok = False
        t.append(ts)
        pos.append(p)
    if changed:
        notes.append(f"{what}: the joint order changes between messages; read by name")
    t = np.asarray(t)
    pos = np.asarray(pos)
    velocity = np.asarray(vel) if vel_ok else None
    # A repeated or backward stamp (a restarted clock, a duplicated message) would break the
    # derivative and the interpolation: keep only samples later than everything before them.
    keep = np.concatenate([[True], t[1:] > np.maximum.accumulate(t)[:-1]]) if len(t) else np.zeros(0, bool)
    if not np.all(keep):
        notes.append(f"{what}: dropped {int(np.sum(~keep))} message(s) with non-increasing stamps")
    return t[keep], pos[keep], None if velocity is None else velocity[keep]


def _reorder(values, mnames, names, what):
    if tuple(names) == JOINT_NAMES:
        return reorder_joints(values, mnames, what)
    missing = [n for n in names if n not in mnames]
    if missing:
        raise InputError(f"{what}: missing names {missing}; expected {list(names)}")
    return values[[mnames.index(n) for n in names]]


def load_rollout(entry: ManifestEntry, outcome: OutcomeConfig = OutcomeConfig()) -> tuple[Rollout, list[str]]:
    """Build one :class:`Rollout` from a recording.

    Missing parts do not raise: the array stays ``None`` and the returned problem list says what
    is missing (the analysis that needs it then skips this rollout). Raises :class:`InputError`
    only when the recording cannot be opened at all or has no policy label.
    """
    path = Path(entry.path)
    if not path.exists():
        raise InputError(f"{path}: recording does not exist")
    try:
        msgs, custom = read_topics(path, (TOPIC_JOINT_STATES, TOPIC_POLICY_EXTRINSICS, TOPIC_OBJECT_POSE))
    except InputError:
        raise
    except Exception as e:  # rosbags raises its own types for every kind of damaged bag
        raise InputError(f"{path}: cannot read the recording ({type(e).__name__}: {e})") from None
    policy = entry.policy or custom.get("policy")
    if not policy:
        raise InputError(f"{path}: no policy label (give 'policy' in the manifest or in the bag's custom_data)")
    tilt = entry.tilt if entry.tilt is not None else float(custom.get("tilt", custom.get("tilt_deg", 0.0)))
    r = Rollout(name=str(path), policy=str(policy), object=entry.object or str(custom.get("object", "")),
                tilt=float(tilt))
    problems = []
    js = msgs[TOPIC_JOINT_STATES]
    if not js:
        problems.append(f"{path}: no joint states on {TOPIC_JOINT_STATES}")
    else:
        try:
            r.t, r.q, r.qdot = _joint_arrays(js, JOINT_NAMES, f"{path} {TOPIC_JOINT_STATES}", r.notes)
        except InputError as e:
            problems.append(str(e))
    ex = msgs[TOPIC_POLICY_EXTRINSICS]
    if not ex:
        problems.append(f"{path}: no estimated extrinsics z_hat on {TOPIC_POLICY_EXTRINSICS}")
    else:
        try:
            r.t_z, r.z_hat, _ = _joint_arrays(ex, EXTRINSICS_NAMES, f"{path} {TOPIC_POLICY_EXTRINSICS}", r.notes)
        except InputError as e:
            problems.append(str(e))
    poses = msgs[TOPIC_OBJECT_POSE]
    if poses:
        tp = np.array([ts for ts, _ in poses])
        xyz = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in poses])
        r.success, r.distance = outcome_from_positions(tp, xyz, outcome.axis, outcome.horizon_s, outcome.threshold_m)
    if entry.success is not None:
        r.success = entry.success
    elif not poses:
        problems.append(f"{path}: no {TOPIC_OBJECT_POSE} and no 'success' in the manifest: outcome unknown")
    return r, problems
