"""wire_world_node: the simulated world behind the robot's wires (tactile_iht.hw.wire_world).

The world of sim_node (same WorldConfig: object, tilt, seed, grasp, skin and field model) in
torque mode behind an Allegro V4 CAN emulator (`can_interface`, `can_channel`, `can_udp_port`)
and a ReSkin board emulator writing firmware frames into a pty behind `reskin_link`; the
hardware graph (reskin_node, binarizer_node, allegro_node, policy_node) runs against it
unchanged. Publishes /object/pose as motion capture would (240 Hz, noise, wall-time stamps),
the skin model's clean signs of each frame on /sim/reskin/model_tactile (stamped when the frame
was written), and /diagnostics (1 Hz: real-time factor, physics step time, CAN state, frames).
Service ~/start (std_srvs/Trigger) powers the hand on; until then the world is held (see
hw.wire_world). `faults`: ["can:stall@5:0.2", "reskin:unplug@8:1", "can:foreign@10:0"], t in s
after the physics starts.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from tactile_iht import constants as C
from iht_ros.rosutil import DEFAULT_QOS, SENSOR_QOS, declare_config, stamp_from_seconds, tactile_cloud
from tactile_iht.hw.wire_world import KEY_REPORT_PAUSE, WORLD_STATUS, WireWorld, parse_faults
from tactile_iht.sim.sensor_effects import MocapNoise
from tactile_iht.sim.world import WorldConfig
from tactile_iht.transforms import wxyz_to_xyzw

from .sim_node import TOPIC_MODEL_SIGNS

CAN_INTERFACES = ("udp_multicast", "socketcan", "virtual")


@dataclass
class WireWorldNodeConfig(WorldConfig):
    """wire_world_node parameters: the world (WorldConfig fields) plus the two wires and mocap."""

    can_interface: str = "udp_multicast"
    """python-can interface of the emulated hand: udp_multicast (across processes, in a private
    network namespace), socketcan (a vcan/can interface), virtual (in-process only)."""
    can_channel: str = "239.74.163.2"
    """udp_multicast group, or the socketcan interface name."""
    can_udp_port: int = 43113
    """udp_multicast port."""
    reskin_link: str = "/tmp/reskin_wire"
    """Symlink to the emulated board's pty (reskin_node's `port`)."""
    reskin_format: str = "binary"
    """Firmware frames: binary or text."""
    mocap_pos_std_m: float = 1e-4
    """Motion capture position noise per axis, m."""
    mocap_rot_std_rad: float = 2e-3
    """Motion capture rotation noise per axis, rad."""
    faults: list[str] = field(default_factory=lambda: [""])
    """Faults 'can:KIND@T:ARG' / 'reskin:KIND@T:ARG', T s after the physics starts ("" = none)."""
    publish_model_signs: bool = True
    """Publish the skin model's clean signs of every frame on /sim/reskin/model_tactile."""
    realtime_priority: int = 40
    """SCHED_FIFO priority of the whole node (0 = normal scheduling): the emulated devices stand in
    for firmware, so below allegro_node's 50 but above everything else; not permitted = a warning."""
    gil_switch_interval_s: float = 0.0005
    """sys.setswitchinterval: how long a thread holds the GIL before the physics thread may take it."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.can_interface not in CAN_INTERFACES:
            raise ValueError(f"can_interface must be one of {CAN_INTERFACES}, got {self.can_interface!r}")
        if self.can_interface == "socketcan" and not os.path.exists(f"/sys/class/net/{self.can_channel}"):
            raise ValueError(f"can_channel {self.can_channel!r}: no such network interface (socketcan)")
        d = os.path.dirname(os.path.abspath(self.reskin_link))
        if not os.path.isdir(d):
            raise ValueError(f"reskin_link {self.reskin_link!r}: the folder {d} does not exist")
        if os.path.exists(self.reskin_link) and not os.path.islink(self.reskin_link):
            raise ValueError(f"reskin_link {self.reskin_link!r} exists and is not a symlink (it is not replaced)")
        MocapNoise(self.mocap_pos_std_m, self.mocap_rot_std_rad)
        if not (0 <= int(self.realtime_priority) <= 99):
            raise ValueError(f"realtime_priority must be in [0, 99], got {self.realtime_priority}")
        if not (1e-5 <= float(self.gil_switch_interval_s) <= 0.1):
            raise ValueError(f"gil_switch_interval_s must be in [1e-5, 0.1] s, got {self.gil_switch_interval_s}")
        parse_faults([f for f in self.faults if f])


def _world_config(cfg: WireWorldNodeConfig) -> WorldConfig:
    import dataclasses
    return WorldConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(WorldConfig)})


class WireWorldNode(Node):
    def __init__(self) -> None:
        super().__init__("wire_world_node")
        self.cfg = c = declare_config(self, WireWorldNodeConfig)
        import gc
        import sys
        from tactile_iht.hw.allegro_hand import apply_realtime
        sys.setswitchinterval(c.gil_switch_interval_s)
        rt_error = apply_realtime(c.realtime_priority, -1)   # before the world's threads start: they inherit it
        if c.realtime_priority == 0:
            try:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        if rt_error:
            self.get_logger().warning(rt_error)
        from tactile_iht.hw.can_transport import PythonCanTransport
        kw = {"port": c.can_udp_port} if c.can_interface == "udp_multicast" else {}
        try:
            transport = PythonCanTransport(c.can_interface, c.can_channel, **kw)
        except Exception as e:  # noqa: BLE001 (python-can raises several kinds)
            raise ValueError(f"can_interface {c.can_interface!r} channel {c.can_channel!r}: cannot open the bus: {e}") from None
        self.pub_pose = self.create_publisher(PoseStamped, C.TOPIC_OBJECT_POSE, SENSOR_QOS)
        self.pub_model = self.create_publisher(PointCloud2, TOPIC_MODEL_SIGNS, SENSOR_QOS) if c.publish_model_signs else None
        self.pub_diag = self.create_publisher(DiagnosticArray, C.TOPIC_DIAGNOSTICS, DEFAULT_QOS)
        self._counts = {"pose": 0, "tactile": 0}
        self._late_seen = 0
        from collections import deque
        self._outq: deque = deque()
        self._out_ev = threading.Event()
        self._closed = threading.Event()
        self._wall_offset = time.time() - time.monotonic()   # stamps: wall time of the sample
        self.wire = WireWorld(_world_config(c), transport, c.reskin_link, c.reskin_format,
                              MocapNoise(c.mocap_pos_std_m, c.mocap_rot_std_rad), [f for f in c.faults if f],
                              on_pose=self._on_pose, on_tactile=self._on_tactile)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_timer(1.0, self._diagnostics)
        self._pub_thread = threading.Thread(target=self._publisher, name="wire_publisher", daemon=True)
        self._pub_thread.start()
        gc.collect()
        gc.freeze()   # the world's arrays out of the collector's view: no full-collection pauses
        self.wire.open()
        g = self.wire.world.grasp
        self.get_logger().info(
            f"wire_world_node: object {c.object} tilt {c.tilt_deg} deg, grasp {c.initial_grasp}"
            f"{' touching ' + ','.join(g.touching) if g else ''}; CAN {c.can_interface}:{c.can_channel}"
            f"{':' + str(c.can_udp_port) if c.can_interface == 'udp_multicast' else ''}; ReSkin {c.reskin_format} on "
            f"{c.reskin_link} -> {self.wire.reskin.slave_name}; held until ~/start")

    def _on_start(self, request, response):
        response.success = True
        response.message = "already started" if self.wire.started else "hand powered on: physics starts at its first torque frame"
        if not self.wire.started:
            self.get_logger().info("~/start: hand powered on")
        self.wire.start()
        return response

    # ------------------------------------------------------------------------ physics thread
    # The physics thread only queues (stamp, data); the publisher thread (same priority) sends.
    # Every thread of this process, DDS's included, runs at realtime_priority (main() applies it
    # before rclpy starts): a normal-priority thread holding the GIL or a DDS lock and preempted
    # by other load stalled the physics, hence the CAN feedback, for 0.1-0.2 s on this machine
    # (the driver's 100 ms watchdog tripped), first with DDS threads at normal priority, then
    # with this thread.
    def _on_pose(self, pose, now: float) -> None:
        self._outq.append(("pose", now + self._wall_offset, pose))
        self._out_ev.set()

    def _on_tactile(self, sample, now: float) -> None:
        self._counts["tactile"] += 1
        if self.pub_model is not None:
            self._outq.append(("tactile", now + self._wall_offset, sample.clean_signs))
            self._out_ev.set()

    def _publisher(self) -> None:
        while not self._closed.is_set():
            self._out_ev.wait(0.05)
            self._out_ev.clear()
            while self._outq:
                kind, t, data = self._outq.popleft()
                try:
                    self._send(kind, t, data)
                except Exception:  # the context was shut down under us (SIGINT)
                    return

    def _send(self, kind: str, t: float, data) -> None:
        stamp = stamp_from_seconds(t)
        if kind == "tactile":
            self.pub_model.publish(tactile_cloud(stamp, data))
            return
        p = PoseStamped()
        p.header.stamp = stamp
        p.header.frame_id = C.FRAME_WORLD
        p.pose.position.x, p.pose.position.y, p.pose.position.z = (float(v) for v in data.pos)
        x, y, z, w = (float(v) for v in wxyz_to_xyzw(data.quat))
        p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w = x, y, z, w
        self.pub_pose.publish(p)
        self._counts["pose"] += 1

    # ------------------------------------------------------------------------------ executor
    def _diagnostics(self) -> None:
        w, e = self.wire, self.wire.emu
        steps = np.asarray(w.plant.step_s[-300:]) * 1e3
        rtf = w.realtime_factor()
        st = DiagnosticStatus(name=WORLD_STATUS, hardware_id=f"mujoco:{self.cfg.object}")
        st.level = DiagnosticStatus.OK
        st.message = ("held (hand powered off)" if not w.started else
                      "hand on, waiting for its first torque frame" if w.t_physics is None else "running")
        # The world is the hand's stand-in: when it does not run on time (this machine overloaded),
        # its position reports pause and the driver sees late, then dead feedback, as it would from
        # a hand that went silent. Said here, so that the run's summary can tell the two apart.
        late, self._late_seen = e.late_reports[self._late_seen:], len(e.late_reports)
        pause_ms = 1e3 * max((g for _, g in late), default=0.0)
        if late:
            st.level = DiagnosticStatus.WARN
            st.message = (f"did not keep real time: position reports paused up to {pause_ms:.0f} ms "
                          f"({len(late)} reports later than {1e3 * e.late_report_s:.0f} ms since the last diagnostics)")
        values = {"realtime_factor": f"{rtf:.4f}" if rtf is not None else "nan",
                  "sim_time_s": f"{w.world.time:.3f}", "physics_steps": str(e.steps),
                  "step_ms_p50": f"{np.percentile(steps, 50):.3f}" if steps.size else "nan",
                  "step_ms_p99": f"{np.percentile(steps, 99):.3f}" if steps.size else "nan",
                  "system_on": str(e.system_on), "torque_frames": str(e.torque_frames),
                  "reskin_frames": str(w.reskin.frames_written), "poses": str(self._counts["pose"]),
                  KEY_REPORT_PAUSE: f"{pause_ms:.1f}"}
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self._out_ev.set()
        self._pub_thread.join(timeout=2.0)
        w = self.wire
        rtf = w.realtime_factor()
        steps = np.asarray(w.plant.step_s) * 1e3
        gaps = np.asarray(w.emu.position_send_gaps[100:]) * 1e3   # (the first are from the hold)
        print(
            f"[wire_world_node] wire world closed: {w.emu.steps} physics steps ({w.world.time:.2f} s sim), real-time factor "
            f"{rtf if rtf is None else round(rtf, 4)}, step p50/p99 "
            f"{np.percentile(steps, 50) if steps.size else float('nan'):.3f}/"
            f"{np.percentile(steps, 99) if steps.size else float('nan'):.3f} ms, "
            f"{w.reskin.frames_written} skin frames, {self._counts['pose']} poses, {w.emu.torque_frames} torque frames, position report gap p99/max "
            f"{np.percentile(gaps, 99) if gaps.size else float('nan'):.2f}/{gaps.max() if gaps.size else float('nan'):.2f} ms",
            flush=True)
        w.stop()


def _priority_from_args(argv: list[str]) -> int:
    """realtime_priority as given on the command line (-p realtime_priority:=N), else the default:
    known before rclpy creates its threads, so that they inherit it (the node applies the
    configured value again; a params-file value only reaches the threads created after it)."""
    for i, a in enumerate(argv):
        if a.startswith("realtime_priority:=") and i > 0 and argv[i - 1] in ("-p", "--param"):
            try:
                return int(a.split(":=", 1)[1])
            except ValueError:
                return 0   # the node then refuses the value in one line
    return int(WireWorldNodeConfig.__dataclass_fields__["realtime_priority"].default)


def main(args=None) -> int:
    import sys
    from iht_ros.rosutil import run_node
    from tactile_iht.hw.allegro_hand import apply_realtime
    apply_realtime(_priority_from_args(list(sys.argv if args is None else args)), -1)
    return run_node(WireWorldNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
