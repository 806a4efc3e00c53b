"""A listener on the graph's topics, used by the supervisor (object displacement), the integration
test (rates) and the latency benchmark: per topic, the wall receive times (monotonic s) and the
header stamps (s), plus the object poses and the last commands and diagnostics.

Runs its own executor in a background thread so callers stay free to supervise processes.
"""
from __future__ import annotations

import threading
import time
from collections import defaultdict

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2

from tactile_iht import constants as C
from tactile_iht.rosutil import COMMAND_QOS, DEFAULT_QOS, SENSOR_QOS, cloud_fields, seconds_from_stamp

TOPICS = {
    C.TOPIC_JOINT_STATES: (JointState, SENSOR_QOS),
    C.TOPIC_RESKIN_TACTILE: (PointCloud2, SENSOR_QOS),
    C.TOPIC_RESKIN_RAW: (PointCloud2, SENSOR_QOS),
    C.TOPIC_OBJECT_POSE: (PoseStamped, SENSOR_QOS),
    C.TOPIC_JOINT_CMD: (JointState, COMMAND_QOS),
    C.TOPIC_POLICY_ACTION: (JointState, SENSOR_QOS),
    C.TOPIC_POLICY_EXTRINSICS: (JointState, SENSOR_QOS),
    C.TOPIC_CLOCK: (Clock, DEFAULT_QOS),
    C.TOPIC_DIAGNOSTICS: (DiagnosticArray, DEFAULT_QOS),
    "/sim/reskin/model_tactile": (PointCloud2, SENSOR_QOS),   # sim_node raw mode: the model's signs
}
SIGN_TOPICS = (C.TOPIC_RESKIN_TACTILE, "/sim/reskin/model_tactile")


class GraphMonitor:
    """Start with :meth:`start`, read the arrays any time, :meth:`stop` at the end.

    keep_tactile: also store every sign array (/reskin/tactile, /sim/reskin/model_tactile) and raw
    field (/reskin/raw, bx by bz) as (stamp, (16, 3))."""

    def __init__(self, name: str = "graph_monitor", keep_tactile: bool = False) -> None:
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
        self.poses: list[tuple[float, float, float, float]] = []  # (stamp, x, y, z)
        self.tactile: dict[str, list[tuple[float, np.ndarray]]] = defaultdict(list)  # topic -> (stamp, (16, 3))
        self.cmds: list[tuple[float, np.ndarray]] = []            # (stamp, positions in message order)
        self.diagnostics: dict[str, dict[str, str]] = {}
        self.keep_tactile = keep_tactile
        for topic, (mtype, qos) in TOPICS.items():
            self.node.create_subscription(mtype, topic, lambda m, t=topic: self._on(t, m), qos)
        self._exec = SingleThreadedExecutor()
        self._exec.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = False

    def _spin(self) -> None:
        while self._running and rclpy.ok():
            self._exec.spin_once(timeout_sec=0.05)

    def _on(self, topic: str, msg) -> None:
        now = time.monotonic()
        with self.lock:
            self.recv[topic].append(now)
            if topic == C.TOPIC_CLOCK:
                self.stamps[topic].append(seconds_from_stamp(msg.clock))
                return
            if topic == C.TOPIC_DIAGNOSTICS:
                for st in msg.status:
                    self.diagnostics[st.name] = {kv.key: kv.value for kv in st.values} | {"_message": st.message,
                                                                                          "_level": str(st.level)}
                return
            t = seconds_from_stamp(msg.header.stamp)
            self.stamps[topic].append(t)
            if topic == C.TOPIC_OBJECT_POSE:
                p = msg.pose.position
                self.poses.append((t, p.x, p.y, p.z))
            elif topic == C.TOPIC_JOINT_CMD:
                self.cmds.append((t, np.asarray(msg.position)))
            elif topic in SIGN_TOPICS and self.keep_tactile:
                self.tactile[topic].append((t, cloud_fields(msg, ("sx", "sy", "sz"))))
            elif topic == C.TOPIC_RESKIN_RAW and self.keep_tactile:
                self.tactile[topic].append((t, cloud_fields(msg, ("bx", "by", "bz"))))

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

    def sim_time(self) -> float:
        with self.lock:
            c = self.stamps.get(C.TOPIC_CLOCK)
            return c[-1] if c else 0.0

    def pose_array(self) -> np.ndarray:
        """(n, 4): stamp s, x, y, z m (world)."""
        with self.lock:
            return np.asarray(self.poses, dtype=np.float64).reshape(-1, 4)
