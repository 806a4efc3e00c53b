"""Thin adapter between rosbag2/MCAP recordings (tactile_iht.io) and the array Recording."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import constants as C
from .recording import Recording, RecordingError, trim_to_commands


def _resent(stamp_ns: np.ndarray, *arrays: np.ndarray) -> np.ndarray:
    """Mask of the samples to keep: a sample with the stamp and content of the one before it is a
    re-send (sim_node in lockstep re-sends its latest samples, same stamps, while it waits for the
    policy's first command), not a new sample."""
    keep = np.ones(len(stamp_ns), bool)
    if len(stamp_ns) > 1:
        same = np.diff(np.asarray(stamp_ns, np.int64)) == 0
        for a in arrays:
            a = np.asarray(a, float).reshape(len(stamp_ns), -1)
            same &= np.all((a[1:] == a[:-1]) | (np.isnan(a[1:]) & np.isnan(a[:-1])), axis=1)
        keep[1:] = ~same
    return keep


def _last_of_stamp(stamp_ns: np.ndarray) -> np.ndarray:
    """Mask keeping the last sample of each run of equal stamps (a repeated stamp with other content:
    a publisher that re-stamped a sample, e.g. before its clock started); the stream's order kept."""
    st = np.asarray(stamp_ns, np.int64)
    keep = np.ones(len(st), bool)
    if len(st) > 1:
        keep[:-1] = st[1:] != st[:-1]
    return keep


def _clean(stamp_ns, stream: str, notes: list[str], *arrays):
    """Mask of the samples to keep: lockstep re-sends (same stamp and content) dropped silently,
    then of the samples sharing a stamp only the last, with a note."""
    k = _resent(stamp_ns, *arrays)
    k2 = np.zeros(len(k), bool)
    idx = np.flatnonzero(k)
    k2[idx[_last_of_stamp(np.asarray(stamp_ns)[idx])]] = True
    n = int(k.sum() - k2.sum())
    if n:
        notes.append(f"{stream}: {n} sample(s) with a repeated timestamp dropped (the last of each stamp kept)")
    return k2


def from_bag(path: str | Path) -> Recording:
    from ..io import BagError, read_bag
    try:
        bag = read_bag(path, require=[C.TOPIC_JOINT_STATES, C.TOPIC_JOINT_CMD])
    except BagError as e:
        raise RecordingError(f"{path}: {e} (the mismatch tool needs {C.TOPIC_JOINT_STATES} and {C.TOPIC_JOINT_CMD})") from e
    js, cmd = bag.joints(C.TOPIC_JOINT_STATES), bag.joints(C.TOPIC_JOINT_CMD)
    labels = dict(bag.labels)
    if C.TOPIC_JOINT_TARGET in bag and len(bag.joints(C.TOPIC_JOINT_TARGET)):
        # a simulator's bag: the targets its PD held, stamped from when they acted (the initial
        # grasp target included), rather than the commands as stamped by their sender
        cmd = bag.joints(C.TOPIC_JOINT_TARGET)
        labels["command_source"] = C.TOPIC_JOINT_TARGET
    if js.names and set(js.names) != set(C.JOINT_NAMES):
        raise RecordingError(f"{path}: joint names {list(js.names)} do not match the contract {list(C.JOINT_NAMES)}")
    ns0 = int(js.stamp_ns[0]) if len(js) else 0
    to_s = lambda ns: (np.asarray(ns, np.int64) - ns0) * 1e-9   # integer offset first: float64 keeps ns
    t0 = 0.0
    notes: list[str] = []
    k = _clean(js.stamp_ns, C.TOPIC_JOINT_STATES, notes, js.position, js.velocity, js.effort)
    kc = _clean(cmd.stamp_ns, labels.get("command_source", C.TOPIC_JOINT_CMD), notes, cmd.position)
    # named by its path: the recorder names every bag folder `bag`
    rec = Recording(name=str(path), t_cmd=to_s(cmd.stamp_ns[kc]) - t0, q_cmd=cmd.position[kc],
                    t_js=to_s(js.stamp_ns[k]) - t0, q=js.position[k], qd=js.velocity[k], effort=js.effort[k],
                    joint_names=tuple(js.names) or C.JOINT_NAMES, meta=labels)
    if C.TOPIC_OBJECT_POSE in bag:
        p = bag.pose(C.TOPIC_OBJECT_POSE)
        k = _clean(p.stamp_ns, C.TOPIC_OBJECT_POSE, notes, p.position, p.quat_wxyz)
        rec.t_pose, rec.obj_pos, rec.obj_quat = to_s(p.stamp_ns[k]) - t0, p.position[k], p.quat_wxyz[k]
    if C.TOPIC_RESKIN_RAW in bag:
        c = bag.cloud(C.TOPIC_RESKIN_RAW)
        f = c.field("bx", "by", "bz")
        k = _clean(c.stamp_ns, C.TOPIC_RESKIN_RAW, notes, f)
        rec.t_tac, rec.field = to_s(c.stamp_ns[k]) - t0, f[k]
    rec.meta["notes"] = notes
    return trim_to_commands(rec)


def load_any(path: str | Path) -> Recording:
    """A .npz array recording or a rosbag2 directory / .mcap file."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"recording {p} does not exist")
    if p.suffix == ".npz":
        return Recording.load(p)
    return from_bag(p)


def to_bag(rec: Recording, path: str | Path, t0_ns: int = 1_700_000_000_000_000_000,
           labels: dict | None = None) -> Path:
    """Write a Recording as a rosbag2 (MCAP) directory with the contract's topics (receive time
    = stamp + 1 ms). NaN-free arrays are written as they are; NaN joint samples are skipped."""
    from ..io import BagWriter, qos_dict
    from ..io import synth
    from ..io.types import TOPIC_TYPES
    ns = lambda t: int(t0_ns + round(float(t) * 1e9))
    sensor, cmd_q = [qos_dict("best_effort", depth=5)], [qos_dict("reliable", depth=1)]
    with BagWriter(path, custom_data={"object": rec.meta.get("object", "none"), **(labels or {})}) as w:
        w.add_topic(C.TOPIC_JOINT_STATES, TOPIC_TYPES[C.TOPIC_JOINT_STATES], sensor)
        w.add_topic(C.TOPIC_JOINT_CMD, TOPIC_TYPES[C.TOPIC_JOINT_CMD], cmd_q)
        for t, q in zip(rec.t_cmd, rec.q_cmd):
            w.write(C.TOPIC_JOINT_CMD, synth.joint_state_cdr(ns(t), q, names=rec.joint_names), ns(t) + 1_000_000)
        for k, t in enumerate(rec.t_js):
            if np.all(np.isfinite(rec.q[k])):
                qd = rec.qd[k] if np.all(np.isfinite(rec.qd[k])) else ()
                ef = rec.effort[k] if np.all(np.isfinite(rec.effort[k])) else ()
                w.write(C.TOPIC_JOINT_STATES, synth.joint_state_cdr(ns(t), rec.q[k], qd, ef, names=rec.joint_names),
                        ns(t) + 1_000_000)
        if rec.has_object:
            w.add_topic(C.TOPIC_OBJECT_POSE, TOPIC_TYPES[C.TOPIC_OBJECT_POSE], sensor)
            for t, p, q in zip(rec.t_pose, rec.obj_pos, rec.obj_quat):
                w.write(C.TOPIC_OBJECT_POSE, synth.pose_cdr(ns(t), p, (q[1], q[2], q[3], q[0])), ns(t) + 1_000_000)
        if rec.has_tactile:
            w.add_topic(C.TOPIC_RESKIN_RAW, TOPIC_TYPES[C.TOPIC_RESKIN_RAW], sensor)
            temp = np.full(16, 30.0)
            for t, f in zip(rec.t_tac, rec.field):
                w.write(C.TOPIC_RESKIN_RAW, synth.raw_cloud_cdr(ns(t), f, temp), ns(t) + 1_000_000)
    return Path(path)
