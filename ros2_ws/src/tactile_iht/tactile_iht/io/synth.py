"""Contract messages as CDR bytes without ROS (rosbags serializer), and a synthetic rollout bag
with a known object motion: for tests, for offline tools that write bags, and for checking the
evaluation against a hand-computable answer.
"""
from __future__ import annotations

import os
from typing import Mapping, Sequence

import numpy as np

from .. import constants as C
from . import types as T
from .writer import BagWriter, qos_dict


def _header(stamp_ns: int, frame_id: str = ""):
    ts = T.typestore().types
    return ts["std_msgs/msg/Header"](stamp=_time(stamp_ns), frame_id=frame_id)


def _time(ns: int):
    ns = int(ns)
    return T.typestore().types["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _ser(msg, msgtype: str) -> bytes:
    return bytes(T.typestore().serialize_cdr(msg, msgtype))


def joint_state_cdr(stamp_ns: int, position: Sequence[float], velocity: Sequence[float] = (),
                    effort: Sequence[float] = (), names: Sequence[str] = C.JOINT_NAMES) -> bytes:
    """sensor_msgs/JointState. Arrays (len(names),) or empty."""
    f = lambda v: np.ascontiguousarray(np.asarray(v, dtype=np.float64).reshape(-1))  # noqa: E731
    msg = T.typestore().types[T.JOINT_STATE](header=_header(stamp_ns), name=list(names), position=f(position),
                                             velocity=f(velocity), effort=f(effort))
    return _ser(msg, T.JOINT_STATE)


def cloud_cdr(stamp_ns: int, fields: Sequence[str], data: np.ndarray, frame_id: str = C.FRAME_PAD) -> bytes:
    """sensor_msgs/PointCloud2 of float32 fields, one row of ``data`` (P, len(fields)) per point."""
    ts = T.typestore().types
    data = np.ascontiguousarray(data, dtype="<f4")
    pf = [ts["sensor_msgs/msg/PointField"](name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(fields)]
    msg = ts[T.POINT_CLOUD2](header=_header(stamp_ns, frame_id), height=1, width=data.shape[0], fields=pf,
                             is_bigendian=False, point_step=4 * len(fields), row_step=4 * len(fields) * data.shape[0],
                             data=np.frombuffer(data.tobytes(), dtype=np.uint8), is_dense=True)
    return _ser(msg, T.POINT_CLOUD2)


def raw_cloud_cdr(stamp_ns: int, field_t: np.ndarray, temperature_c: np.ndarray) -> bytes:
    """/reskin/raw layout: x,y,z (taxel positions), bx,by,bz (T, (16, 3)), temperature (degC, (16,))."""
    data = np.column_stack([C.TAXEL_POS_PAD, field_t, temperature_c])
    return cloud_cdr(stamp_ns, ("x", "y", "z", "bx", "by", "bz", "temperature"), data)


def tactile_cloud_cdr(stamp_ns: int, signs: np.ndarray) -> bytes:
    """/reskin/tactile layout: x,y,z and sx, sy in {-1,0,1}, sz in {0,1} ((16, 3))."""
    return cloud_cdr(stamp_ns, ("x", "y", "z", "sx", "sy", "sz"), np.column_stack([C.TAXEL_POS_PAD, signs]))


def pose_cdr(stamp_ns: int, position: Sequence[float], quat_xyzw: Sequence[float] = (0, 0, 0, 1),
             frame_id: str = C.FRAME_WORLD) -> bytes:
    ts = T.typestore().types
    p = ts["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]), z=float(position[2]))
    q = ts["geometry_msgs/msg/Quaternion"](x=float(quat_xyzw[0]), y=float(quat_xyzw[1]), z=float(quat_xyzw[2]),
                                           w=float(quat_xyzw[3]))
    msg = ts[T.POSE_STAMPED](header=_header(stamp_ns, frame_id), pose=ts["geometry_msgs/msg/Pose"](position=p, orientation=q))
    return _ser(msg, T.POSE_STAMPED)


def diagnostics_cdr(stamp_ns: int, statuses: Sequence[tuple[str, int, str, Mapping[str, str]]]) -> bytes:
    """diagnostic_msgs/DiagnosticArray from (name, level, message, values) tuples."""
    ts = T.typestore().types
    kv = ts["diagnostic_msgs/msg/KeyValue"]
    st = [ts["diagnostic_msgs/msg/DiagnosticStatus"](level=int(lv), name=n, message=m, hardware_id="",
                                                     values=[kv(key=k, value=str(v)) for k, v in vals.items()])
          for n, lv, m, vals in statuses]
    return _ser(ts[T.DIAGNOSTIC_ARRAY](header=_header(stamp_ns), status=st), T.DIAGNOSTIC_ARRAY)


def clock_cdr(ns: int) -> bytes:
    return _ser(T.typestore().types[T.CLOCK](clock=_time(ns)), T.CLOCK)


# The scene's resting orientation of a cylinder: its axis (local z) along world +y.
LYING_XYZW = (-float(np.sqrt(0.5)), 0.0, 0.0, float(np.sqrt(0.5)))


def object_motion(t: np.ndarray, speed_m_s: float = 0.01, start=(-0.0223, 0.0, 0.045)) -> np.ndarray:
    """The scripted motion used by the tests: constant speed along world +y from a start resting on
    the pad (pad centre x, cylinder-radius height). t (N,) s -> (N, 3) m."""
    p = np.tile(np.asarray(start, dtype=np.float64), (len(t), 1))
    p[:, 1] += speed_m_s * np.asarray(t)
    return p


def write_synthetic_bag(path: str | os.PathLike, duration_s: float = 4.0, speed_m_s: float = 0.01,
                        t0_ns: int = 1_700_000_000_000_000_000, labels: Mapping[str, str] | None = None,
                        topics: Sequence[str] | None = None) -> dict[str, int]:
    """A bag of every contract topic at its rate with the object moving at ``speed_m_s`` along
    +y (see :func:`object_motion`) and sinusoidal joints; receive time = stamp + 1 ms.
    Returns the message count per topic."""
    rates = {C.TOPIC_JOINT_STATES: C.PD_HZ, C.TOPIC_RESKIN_RAW: C.RESKIN_HZ, C.TOPIC_RESKIN_TACTILE: C.RESKIN_HZ,
             C.TOPIC_OBJECT_POSE: C.MOCAP_HZ, C.TOPIC_JOINT_CMD: C.POLICY_HZ, C.TOPIC_POLICY_ACTION: C.POLICY_HZ,
             C.TOPIC_POLICY_EXTRINSICS: C.POLICY_HZ, C.TOPIC_DIAGNOSTICS: 1.0}
    if topics is not None:
        rates = {k: v for k, v in rates.items() if k in topics}
    sensor = [qos_dict("best_effort", depth=5)]
    qos = {C.TOPIC_JOINT_CMD: [qos_dict("reliable", depth=1)], C.TOPIC_DIAGNOSTICS: [qos_dict("reliable", depth=10)]}
    events = []
    for topic, hz in rates.items():
        n = int(np.floor(duration_s * hz)) + 1
        events += [(int(t0_ns + round(k * 1e9 / hz)), topic, k / hz) for k in range(n)]
    events.sort()
    counts: dict[str, int] = {}
    with BagWriter(path, custom_data=labels or {}) as w:
        for topic in rates:
            w.add_topic(topic, T.TOPIC_TYPES[topic], qos.get(topic, sensor))
        for stamp, topic, t in events:
            q = C.HOME_POSE + 0.1 * np.sin(2 * np.pi * 1.0 * t + np.arange(16))
            if topic == C.TOPIC_JOINT_STATES:
                data = joint_state_cdr(stamp, q, np.zeros(16), np.zeros(16))
            elif topic in (C.TOPIC_JOINT_CMD, C.TOPIC_POLICY_ACTION):
                data = joint_state_cdr(stamp, q if topic == C.TOPIC_JOINT_CMD else np.sin(t + np.arange(16)))
            elif topic == C.TOPIC_POLICY_EXTRINSICS:
                data = joint_state_cdr(stamp, np.cos(t + np.arange(C.EXTRINSICS_DIM)), names=C.EXTRINSICS_NAMES)
            elif topic == C.TOPIC_RESKIN_RAW:
                data = raw_cloud_cdr(stamp, 1e-4 * np.sin(t + np.arange(48)).reshape(16, 3), np.full(16, 30.0))
            elif topic == C.TOPIC_RESKIN_TACTILE:
                s = np.sign(np.sin(t * 3 + np.arange(48))).reshape(16, 3)
                s[:, 2] = s[:, 2] > 0
                data = tactile_cloud_cdr(stamp, s)
            elif topic == C.TOPIC_OBJECT_POSE:
                data = pose_cdr(stamp, object_motion(np.array([t]), speed_m_s)[0], LYING_XYZW)
            else:
                data = diagnostics_cdr(stamp, [("synthetic", 0, "ok", {"rate_hz": "300.0"})])
            w.write(topic, data, stamp + 1_000_000)
            counts[topic] = counts.get(topic, 0) + 1
    return counts
