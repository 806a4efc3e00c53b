"""Replay a bag into a rerun recording (the viewer's ``--bag`` mode), without ROS."""
from __future__ import annotations

import numpy as np

from .. import constants as C
from ..io import Bag, read_bag
from .logger import RerunLogger


def _every(t: np.ndarray, hz: float) -> np.ndarray:
    """Indices of samples at most hz apart (first sample of each 1/hz bin); all for hz <= 0."""
    if hz <= 0 or len(t) == 0:
        return np.arange(len(t))
    bins = np.floor((t - t[0]) * hz).astype(np.int64)
    return np.flatnonzero(np.r_[True, np.diff(bins) > 0])


def log_bag(bag: Bag | str, logger: RerunLogger, hand_hz: float = 30.0, tactile_hz: float = 0.0,
            pose_hz: float = 60.0, progress: bool = False) -> dict[str, int]:
    """Log a bag's contract topics: scalar series in full (columns), the 3D hand, object and
    taxels at most hand_hz / pose_hz / tactile_hz per second of bag time (0 = every message).
    Returns the rows logged per entity."""
    if not isinstance(bag, Bag):
        bag = read_bag(bag, progress=progress)
    n: dict[str, int] = {}
    for topic, ent in ((C.TOPIC_JOINT_STATES, "joints/position"), (C.TOPIC_JOINT_CMD, "joints/target"),
                       (C.TOPIC_POLICY_ACTION, "policy/action"), (C.TOPIC_POLICY_EXTRINSICS, "policy/extrinsics")):
        if topic in bag and len(bag[topic]):
            js = bag.joints(topic)
            logger.log_series(ent, js.stamp, js.position)
            n[ent] = len(js)
            if topic == C.TOPIC_JOINT_STATES:
                if np.all(np.isfinite(js.velocity)):
                    logger.log_series("joints/velocity", js.stamp, js.velocity)
                idx = _every(js.stamp, hand_hz)
                for i in idx:
                    logger.log_hand(js.stamp[i], js.position[i])
                n["hand"] = len(idx)
    if C.TOPIC_OBJECT_POSE in bag and len(bag.pose()):
        p = bag.pose()
        idx = _every(p.stamp, pose_hz)
        q = p.quat_wxyz
        for i in idx:
            logger.log_object_pose(p.stamp[i], p.position[i], q[i])
        n["world/object"] = len(idx)
    tac_topic = C.TOPIC_RESKIN_TACTILE if C.TOPIC_RESKIN_TACTILE in bag else C.TOPIC_RESKIN_RAW
    if tac_topic in bag and len(bag[tac_topic]):
        c = bag.cloud(tac_topic)
        raw = tac_topic == C.TOPIC_RESKIN_RAW
        vals = c.field("bx", "by", "bz") if raw else c.field("sx", "sy", "sz")
        idx = _every(c.stamp, tactile_hz)
        for i in idx:
            logger.log_tactile(c.stamp[i], vals[i], raw=raw)
        n["world/taxels"] = len(idx)
    logger.flush()
    return n
