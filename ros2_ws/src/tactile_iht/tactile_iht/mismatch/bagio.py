"""Thin adapter between rosbag2/MCAP recordings (tactile_iht.io) and the array Recording."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import constants as C
from .recording import Recording, RecordingError


def from_bag(path: str | Path) -> Recording:
    from ..io import BagError, read_bag
    try:
        bag = read_bag(path, require=[C.TOPIC_JOINT_STATES, C.TOPIC_JOINT_CMD])
    except BagError as e:
        raise RecordingError(f"{path}: {e} (the mismatch tool needs {C.TOPIC_JOINT_STATES} and {C.TOPIC_JOINT_CMD})") from e
    js, cmd = bag.joints(C.TOPIC_JOINT_STATES), bag.joints(C.TOPIC_JOINT_CMD)
    if js.names and set(js.names) != set(C.JOINT_NAMES):
        raise RecordingError(f"{path}: joint names {list(js.names)} do not match the contract {list(C.JOINT_NAMES)}")
    to_s = lambda ns: np.asarray(ns, np.int64) * 1e-9
    t0 = float(to_s(js.stamp_ns[:1])[0]) if len(js) else 0.0
    rec = Recording(name=Path(path).stem, t_cmd=to_s(cmd.stamp_ns) - t0, q_cmd=cmd.position,
                    t_js=to_s(js.stamp_ns) - t0, q=js.position, qd=js.velocity, effort=js.effort,
                    joint_names=tuple(js.names) or C.JOINT_NAMES, meta=dict(bag.labels))
    if C.TOPIC_OBJECT_POSE in bag:
        p = bag.pose(C.TOPIC_OBJECT_POSE)
        rec.t_pose, rec.obj_pos, rec.obj_quat = to_s(p.stamp_ns) - t0, p.position, p.quat_wxyz
    if C.TOPIC_RESKIN_RAW in bag:
        c = bag.cloud(C.TOPIC_RESKIN_RAW)
        rec.t_tac, rec.field = to_s(c.stamp_ns) - t0, c.field("bx", "by", "bz")
    return rec


def load_any(path: str | Path) -> Recording:
    """A .npz array recording or a rosbag2 directory / .mcap file."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"recording {p} does not exist")
    if p.suffix == ".npz":
        return Recording.load(p)
    return from_bag(p)
