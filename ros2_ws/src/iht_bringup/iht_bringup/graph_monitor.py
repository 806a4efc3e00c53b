"""A listener on the graph's topics, used by the supervisor (object displacement), the integration
test (rates) and the latency benchmark: per topic, the wall receive times (monotonic s) and the
header stamps (s), plus the object poses and the last commands and diagnostics.

Runs its own executor in a background thread so callers stay free to supervise processes.
"""
from __future__ import annotations

import os
import struct
import threading
import time
from collections import defaultdict

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2

from tactile_iht import constants as C
from rclpy.serialization import deserialize_message
from iht_ros.rosutil import COMMAND_QOS, DEFAULT_QOS, SENSOR_QOS, TARGET_QOS, cloud_fields

_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time in little-endian CDR

TOPICS = {
    C.TOPIC_JOINT_STATES: (JointState, SENSOR_QOS),
    C.TOPIC_RESKIN_TACTILE: (PointCloud2, SENSOR_QOS),
    C.TOPIC_RESKIN_RAW: (PointCloud2, SENSOR_QOS),
    C.TOPIC_OBJECT_POSE: (PoseStamped, SENSOR_QOS),
    C.TOPIC_JOINT_CMD: (JointState, COMMAND_QOS),
    C.TOPIC_JOINT_TARGET: (JointState, TARGET_QOS),   # sim_node: the held targets, from when they act
    C.TOPIC_POLICY_ACTION: (JointState, SENSOR_QOS),
    C.TOPIC_POLICY_EXTRINSICS: (JointState, SENSOR_QOS),
    C.TOPIC_CLOCK: (Clock, DEFAULT_QOS),
    C.TOPIC_DIAGNOSTICS: (DiagnosticArray, DEFAULT_QOS),
    "/sim/reskin/model_tactile": (PointCloud2, SENSOR_QOS),   # sim_node raw mode: the model's signs
}
SIGN_TOPICS = (C.TOPIC_RESKIN_TACTILE, "/sim/reskin/model_tactile")


def _add_nice(tid: int, nice: int) -> None:
    try:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
    except (ProcessLookupError, PermissionError):   # a thread that ended; raising needs no privilege
        pass


class GraphMonitor:
    """Start with :meth:`start`, read the arrays any time, :meth:`stop` at the end.

    keep_joints: store /allegro/joint_states content (about 0.1 MB/s; the supervisor does not).
    keep_tactile: also store every sign array (/reskin/tactile, /sim/reskin/model_tactile) and raw
    field (/reskin/raw, bx by bz) as (stamp, (16, 3)).
    topics: subscribe to these only (default: every topic of TOPICS). A listener on a busy
    machine keeps up best with the fewest topics: the supervisor takes the object poses and the
    policy's commands and actions, not the 300 Hz joint states and /clock.
    depth: subscription queue depth per topic (messages it may fall behind by before the oldest
    are dropped).
    nice: added to the niceness of the monitor's spin thread (the Python callbacks, its cost): a
    listener that must yield the CPU to the graph it watches, as the supervisor's does. DDS's
    receive threads keep their priority and fill the deep queues meanwhile (niced too, they lost
    poses under load: gaps in a --fast run beside two busy processes), and the calling thread
    keeps its own, which the processes it starts inherit."""

    def __init__(self, name: str = "graph_monitor", keep_tactile: bool = False, keep_joints: bool = True,
                 topics=None, depth: int = 500, nice: int = 0) -> None:
        if not 0 <= int(nice) <= 19:
            raise ValueError(f"GraphMonitor: nice must be in [0, 19], got {nice}")
        self.nice = int(nice)
        self._own_context = not rclpy.ok()
        if self._own_context:
            # No rclpy signal handlers: the supervisor's Ctrl-C must reach Python as
            # KeyboardInterrupt so it can stop the children in order.
            from rclpy.signals import SignalHandlerOptions
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name)
        self.lock = threading.Lock()
        self.recv: dict[str, list[float]] = defaultdict(list)
        self.stamps: dict[str, list[float]] = defaultdict(list)
        self._raw: dict[str, list[tuple[float, bytes]]] = defaultdict(list)
        self._keep = {C.TOPIC_OBJECT_POSE, C.TOPIC_JOINT_CMD, C.TOPIC_POLICY_ACTION}
        if keep_joints:
            self._keep.add(C.TOPIC_JOINT_STATES)
        if keep_tactile:
            self._keep |= {C.TOPIC_RESKIN_RAW, *SIGN_TOPICS}
        self.diagnostics: dict[str, dict[str, str]] = {}
        unknown = sorted(set(topics or ()) - set(TOPICS))
        if unknown:
            raise ValueError(f"GraphMonitor: unknown topics {unknown}; known: {sorted(TOPICS)}")
        self.topics = tuple(TOPICS) if topics is None else tuple(topics)
        self._subs = {}
        for topic in self.topics:
            mtype, qos = TOPICS[topic]
            # Deep queues: a listener on a busy machine falls behind in bursts; counting rates
            # must not turn that into drops (same reliability as the contract, so QoS-compatible).
            deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=qos.reliability,
                              durability=qos.durability)
            self._subs[topic] = self.node.create_subscription(mtype, topic, lambda m, t=topic: self._on(t, m), deep,
                                                              raw=True)
        self._exec = SingleThreadedExecutor()
        self._exec.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = False

    def _spin(self) -> None:
        if self.nice:
            _add_nice(threading.get_native_id(), self.nice)
        while self._running and rclpy.ok():
            self._exec.spin_once(timeout_sec=0.05)

    def _on(self, topic: str, data: bytes) -> None:
        """Raw (serialized) callback: the stamp is read straight from the CDR bytes (every topic
        here starts with a stamp: header.stamp or Clock.clock, after the 4-byte encapsulation),
        content is kept as bytes and decoded on demand, so a busy machine does not make this
        listener drop what it is counting."""
        now = time.monotonic()
        sec, nsec = _STAMP.unpack_from(data, 4)
        t = sec + 1e-9 * nsec
        with self.lock:
            self.recv[topic].append(now)
            self.stamps[topic].append(t)
            if topic in self._keep:
                self._raw[topic].append((t, data))
        if topic == C.TOPIC_DIAGNOSTICS:
            msg = deserialize_message(data, DiagnosticArray)
            with self.lock:
                for st in msg.status:
                    self.diagnostics[st.name] = {kv.key: kv.value for kv in st.values} | {
                        "_message": st.message, "_level": str(st.level)}

    def _decoded(self, topic: str, fn):
        with self.lock:
            items = list(self._raw.get(topic, ()))
        mtype = TOPICS[topic][0]
        return [(t, fn(deserialize_message(d, mtype))) for t, d in items]

    @property
    def cmds(self) -> list[tuple[float, np.ndarray]]:
        """/allegro/joint_cmd: (stamp, positions in message order)."""
        return self._decoded(C.TOPIC_JOINT_CMD, lambda m: np.asarray(m.position))

    @property
    def actions(self) -> list[tuple[float, np.ndarray]]:
        """/policy/action: (stamp, raw action in message order, CAN names)."""
        return self._decoded(C.TOPIC_POLICY_ACTION, lambda m: np.asarray(m.position))

    @property
    def joints(self) -> list[tuple[float, np.ndarray]]:
        """/allegro/joint_states: (stamp, positions in message order)."""
        return self._decoded(C.TOPIC_JOINT_STATES, lambda m: np.asarray(m.position))

    @property
    def tactile(self) -> dict[str, list[tuple[float, np.ndarray]]]:
        """Sign topics -> (stamp, (16, 3) sx sy sz); /reskin/raw -> (stamp, (16, 3) bx by bz)."""
        out = {t: self._decoded(t, lambda m: cloud_fields(m, ("sx", "sy", "sz"))) for t in SIGN_TOPICS}
        out[C.TOPIC_RESKIN_RAW] = self._decoded(C.TOPIC_RESKIN_RAW, lambda m: cloud_fields(m, ("bx", "by", "bz")))
        return out

    def start(self) -> "GraphMonitor":
        self._running = True
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running = False
        self._thread.join(timeout=2.0)
        self._exec.remove_node(self.node)
        self.node.destroy_node()
        if self._own_context and rclpy.ok():
            rclpy.shutdown()

    # ------------------------------------------------------------------------------------- reads
    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.recv.get(topic, ()))

    def rate(self, topic: str, t_from: float, t_to: float, clock: str = "stamp") -> float:
        """Messages per second with stamps (sim time; clock='stamp') or receive times (wall,
        clock='recv') in [t_from, t_to)."""
        with self.lock:
            ts = np.asarray((self.stamps if clock == "stamp" else self.recv).get(topic, ()), dtype=np.float64)
        n = np.count_nonzero((ts >= t_from) & (ts < t_to))
        return n / max(t_to - t_from, 1e-9)

    def publisher_count(self, topic: str) -> int:
        """Publishers this listener's subscription to topic is matched with (0: not yet discovered)."""
        return self._subs[topic].get_publisher_count()

    def first_stamp(self, topic: str) -> float:
        """Earliest stamp received on topic (s; arrival order is not stamp order), +inf before the first."""
        with self.lock:
            st = self.stamps.get(topic)
            return min(st) if st else float("inf")

    def last_stamp(self, topic: str) -> float:
        """Stamp of the newest message received on topic (s), -inf before the first."""
        with self.lock:
            st = self.stamps.get(topic)
            return st[-1] if st else float("-inf")

    def sim_time(self) -> float:
        with self.lock:
            c = self.stamps.get(C.TOPIC_CLOCK)
            return c[-1] if c else 0.0

    def pose_array(self) -> np.ndarray:
        """(n, 4): stamp s, x, y, z m (world)."""
        rows = self._decoded(C.TOPIC_OBJECT_POSE, lambda m: (m.pose.position.x, m.pose.position.y, m.pose.position.z))
        return np.asarray([(t, *p) for t, p in rows], dtype=np.float64).reshape(-1, 4)
