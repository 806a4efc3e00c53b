"""viewer_node: the live rerun view of the graph (tactile_iht.viz.RerunLogger): joints and
targets, the 16 taxels as a heatmap at their positions, the hand and object in 3D, the policy's
actions and extrinsics. Writes an .rrd file and/or streams to a rerun viewer; ``serve: true``
starts a local server (127.0.0.1, memory-limited) with a web viewer.

    viewer_node --ros-args -p serve:=true          # then open http://127.0.0.1:9090
    viewer_node --bag runs/bag_01 [--rrd out.rrd]  # replay a bag, no ROS graph needed

The .rrd opens on the logger's blueprint (3D view of hand, object and taxels, taxel heatmap,
joint and policy plots) with the ``time`` timeline in seconds from the start, and is compacted
when the node stops (``[viewer_node] wrote <rrd>: <n> chunks (compacted from <m>)``).

Subscriptions are best effort (they match reliable and best-effort publishers; a viewer may
skip a message, the recorder may not), with a deep queue so that a busy moment (a 3D update)
does not drop the 300 Hz joint states.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2

from tactile_iht import constants as C
from iht_ros.rosutil import (JointOrderError, cloud_fields, declare_config, joint_vector,
                                 run_node, seconds_from_stamp, set_process_scheduling)


@dataclass
class ViewerConfig:
    rrd_path: str = "iht_viewer.rrd"
    """Write the recording to this .rrd file ("" = none; relative paths are under the working directory)."""
    connect_url: str = ""
    """Also stream to a running rerun viewer or server, e.g. rerun+http://127.0.0.1:9876/proxy."""
    serve: bool = False
    """Start a local rerun server bound to 127.0.0.1 (gRPC grpc_port, web viewer web_port) and stream to it."""
    grpc_port: int = 9876
    """gRPC port of the local server (serve: true)."""
    web_port: int = 9090
    """Web viewer port of the local server (serve: true)."""
    memory_limit: str = "1GB"
    """Memory limit of the local server; the oldest data is dropped beyond it (e.g. 1GB, 25%)."""
    tactile_topic: str = C.TOPIC_RESKIN_TACTILE
    """Tactile topic drawn on the taxels: /reskin/tactile (sx, sy, sz) or /reskin/raw (bx, by, bz)."""
    hand_hz: float = 30.0
    """3D hand pose updates per second (forward kinematics of the scene model)."""
    scene_object: str = "cylinder_train"
    """Object whose geometry is drawn (tactile_iht.sim.objects name, or none)."""
    nice: int = 10
    """Niceness the node adds to its own process at start (0-19). The viewer is an observer (best
    effort, it may skip a message); at 10 it yields the CPU to the control path (drivers,
    binarizer, policy) on a loaded machine instead of sharing it equally (docs/sim_graph.md)."""

    def __post_init__(self) -> None:
        if not (self.rrd_path or self.connect_url or self.serve):
            raise ValueError("set at least one of rrd_path, connect_url, serve (where the view goes)")
        if self.tactile_topic not in (C.TOPIC_RESKIN_TACTILE, C.TOPIC_RESKIN_RAW):
            raise ValueError(f"tactile_topic must be {C.TOPIC_RESKIN_TACTILE} or {C.TOPIC_RESKIN_RAW}, "
                             f"got {self.tactile_topic!r}")
        if not 0.0 < self.hand_hz <= 1000.0:
            raise ValueError(f"hand_hz must be in (0, 1000], got {self.hand_hz}")
        if not 0 <= self.nice <= 19:
            raise ValueError(f"nice must be in [0, 19], got {self.nice}")
        for name in ("grpc_port", "web_port"):
            if not 1 <= getattr(self, name) <= 65535:
                raise ValueError(f"{name} must be a TCP port 1..65535, got {getattr(self, name)}")


VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)


class ViewerNode(Node):
    def __init__(self) -> None:
        super().__init__("viewer_node")
        self.cfg = declare_config(self, ViewerConfig)
        if self.cfg.nice and (err := set_process_scheduling(nice=self.cfg.nice)):
            self.get_logger().warning(err)
        self.server = None
        self.viz = None
        self._last_hand = -1e18
        self._warned: set[str] = set()
        self.create_subscription(JointState, C.TOPIC_JOINT_STATES, self._on_joints, VIEW_QOS)
        self.create_subscription(JointState, C.TOPIC_JOINT_CMD, self._on_cmd, VIEW_QOS)
        self.create_subscription(JointState, C.TOPIC_POLICY_ACTION, self._on_action, VIEW_QOS)
        self.create_subscription(JointState, C.TOPIC_POLICY_EXTRINSICS, self._on_extrinsics, VIEW_QOS)
        self.create_subscription(PoseStamped, C.TOPIC_OBJECT_POSE, self._on_pose, VIEW_QOS)
        self.create_subscription(PointCloud2, self.cfg.tactile_topic, self._on_tactile, VIEW_QOS)
        # The scene model and rerun take seconds to load on a busy machine: do it once spinning,
        # so that a shutdown request meanwhile ends the node cleanly.
        self._setup_timer = self.create_timer(0.0, self._setup)

    def _setup(self) -> None:
        self._setup_timer.cancel()
        from tactile_iht.sim.scene import SceneConfig
        from tactile_iht.viz import RerunLogger, start_server
        url = self.cfg.connect_url or None
        if self.cfg.serve:
            self.server, url = start_server(self.cfg.grpc_port, self.cfg.web_port, self.cfg.memory_limit)
            self.get_logger().info(f"rerun server on {url}; web viewer http://127.0.0.1:{self.cfg.web_port}")
        self.viz = RerunLogger("tactile_iht_live", rrd_path=self.cfg.rrd_path or None, connect_url=url,
                               scene=SceneConfig(object=self.cfg.scene_object))
        self.get_logger().info("viewing the graph" + (f"; writing {self.cfg.rrd_path}" if self.cfg.rrd_path else ""))

    def _warn_once(self, key: str, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().warn(text)

    def _on_joints(self, msg: JointState) -> None:
        if self.viz is None:
            return
        try:
            q = joint_vector(msg)
            qd = joint_vector(msg, "velocity") if len(msg.velocity) else None
        except JointOrderError as e:
            return self._warn_once("joints", f"{C.TOPIC_JOINT_STATES}: {e}")
        t = seconds_from_stamp(msg.header.stamp)
        self.viz.log_joint_state(t, q, qd)
        if t - self._last_hand >= 1.0 / self.cfg.hand_hz:
            self._last_hand = t
            self.viz.log_hand(t, q)

    def _on_cmd(self, msg: JointState) -> None:
        if self.viz is None:
            return
        try:
            self.viz.log_joint_target(seconds_from_stamp(msg.header.stamp), joint_vector(msg))
        except JointOrderError as e:
            self._warn_once("cmd", f"{C.TOPIC_JOINT_CMD}: {e}")

    def _on_action(self, msg: JointState) -> None:
        if self.viz is None:
            return
        try:
            self.viz.log_action(seconds_from_stamp(msg.header.stamp), joint_vector(msg))
        except JointOrderError as e:
            self._warn_once("action", f"{C.TOPIC_POLICY_ACTION}: {e}")

    def _on_extrinsics(self, msg: JointState) -> None:
        if self.viz is None:
            return
        try:
            self.viz.log_extrinsics(seconds_from_stamp(msg.header.stamp), joint_vector(msg, names=C.EXTRINSICS_NAMES))
        except JointOrderError as e:
            self._warn_once("extrinsics", f"{C.TOPIC_POLICY_EXTRINSICS}: {e}")

    def _on_pose(self, msg: PoseStamped) -> None:
        if self.viz is None:
            return
        p, o = msg.pose.position, msg.pose.orientation
        self.viz.log_object_pose(seconds_from_stamp(msg.header.stamp), (p.x, p.y, p.z), (o.w, o.x, o.y, o.z))

    def _on_tactile(self, msg: PointCloud2) -> None:
        if self.viz is None:
            return
        raw = self.cfg.tactile_topic == C.TOPIC_RESKIN_RAW
        try:
            v = cloud_fields(msg, ("bx", "by", "bz") if raw else ("sx", "sy", "sz"))
        except ValueError as e:
            return self._warn_once("tactile", f"{self.cfg.tactile_topic}: {e}")
        if v.shape[0] != C.NUM_TAXELS:
            return self._warn_once("taxels", f"{self.cfg.tactile_topic}: {v.shape[0]} points, expected {C.NUM_TAXELS}")
        self.viz.log_tactile(seconds_from_stamp(msg.header.stamp), v, raw=raw)

    def close(self) -> None:
        if self.viz is not None:
            self.viz.close()
            if self.viz.compaction is not None:
                before, after = self.viz.compaction
                # print, not the logger: the logging context may be gone at this point.
                print(f"[viewer_node] wrote {self.cfg.rrd_path}: {after} chunks (compacted from {before})", flush=True)
        if self.server is not None:
            from tactile_iht.viz.server import stop_server
            stop_server(self.server)


def replay_main(argv: list[str]) -> int:
    """viewer_node --bag BAG [--rrd OUT] [--connect URL]: replay without ROS."""
    ap = argparse.ArgumentParser(prog="viewer_node --bag")
    ap.add_argument("--bag", required=True)
    ap.add_argument("--rrd", default="")
    ap.add_argument("--connect", default="")
    args, _ = ap.parse_known_args(argv)
    from tactile_iht.viz.__main__ import main as viz_main
    return viz_main([args.bag] + (["--rrd", args.rrd] if args.rrd else []) +
                    (["--connect", args.connect] if args.connect else []))


def main(args=None) -> int:
    argv = sys.argv[1:] if args is None else list(args)
    if "--bag" in argv:
        return replay_main(argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv)
    # Stop requests wait for the callback in hand (run_node deferred_stop, as the recorder):
    # rclpy's SIGINT otherwise raises KeyboardInterrupt inside a callback, which cuts a 3D frame
    # (log_hand's ~20 transforms) in half and would corrupt any logging state kept in Python.
    return run_node(ViewerNode, args, deferred_stop=True)


if __name__ == "__main__":
    raise SystemExit(main())
