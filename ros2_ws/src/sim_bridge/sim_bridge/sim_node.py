"""sim_node: the MuJoCo world (tactile_iht.sim.world) standing in for reskin_node + allegro_node.

Subscribes /allegro/joint_cmd (by joint name, reliable depth 1). Publishes /allegro/joint_states
(300 Hz), /reskin/tactile or /reskin/raw (78 Hz, `tactile_mode`), /object/pose (240 Hz, world),
/clock (every physics step) and /diagnostics (1 Hz). Services ~/reset and ~/start
(std_srvs/Trigger; ~/start ends the hold of `start_on_request`).

/sim/joint_target (JointState, reliable, depth 100): the targets the PD holds, stamped
with the sim time from which they act: at every 1/20 s control boundary (the episode's initial
grasp target at its t = 0) and each command at the physics step it took effect (its arrival, not its stamp: in real time a
command arrives 1-4 steps after the boundary it is stamped with, and in lockstep the first,
off-boundary ramp command waits for the next boundary). The mismatch tool replays these.

Parameter `command_timing` ("arrival" default | "stamp"): "stamp" is the graph replay's
(`sim_graph --replay`, docs/mismatch.md): commands are queued (reliable, depth 100) and each acts
from the first physics step that starts at or after its stamp; with lockstep the world waits at
every control boundary for a command stamped at or after the next one (the replay sends the held
target at every boundary), so every command stamped before it has arrived.

Parameter `overlay` (path, "" = none): a mismatch overlay YAML (docs/mismatch.md) applied to the
world's model, published joint states and raw field (WorldConfig.overlay).

Physics runs in its own thread against a monotonic deadline (executor timers cannot hold 300 Hz
in rclpy) and publishes from there; the executor thread only receives commands and serves reset.
Stamps are sim time; other nodes run with use_sim_time.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2
from std_srvs.srv import Trigger

from tactile_iht import constants as C
from iht_ros.rosutil import (COMMAND_QOS, DEFAULT_QOS, SENSOR_QOS, TARGET_QOS, JointOrderError,
                                 declare_config, joint_state_msg, joint_vector, raw_cloud, seconds_from_stamp,
                                 stamp_from_seconds,
                                 tactile_cloud)
from tactile_iht.hw.allegro_can import rad_to_ticks, ticks_to_rad
from tactile_iht.sim.sensor_effects import MocapNoise
from tactile_iht.sim.world import World, WorldConfig
from tactile_iht.transforms import wxyz_to_xyzw

# Raw mode only: the skin model's clean thresholded signs for the same samples (same stamps), so
# the binarizer's output on /reskin/tactile can be compared with what the model says.
TOPIC_MODEL_SIGNS = "/sim/reskin/model_tactile"
STAMP_TOL_S = 1e-6            # command_timing "stamp": a stamp this close to a step's start is that step
LOCKSTEP_FIRST_WAIT_S = 60.0  # lockstep: wall seconds to wait for the very first command


@dataclass
class SimNodeConfig(WorldConfig):
    """sim_node parameters: the world (WorldConfig fields) plus pacing."""

    real_time_factor: float = 1.0
    """Sim seconds per wall second; 0 = as fast as possible (consumers follow /clock)."""
    start_paused_s: float = 0.0
    """Wall seconds to hold time at 0 after start-up (lets subscribers connect before t advances)."""
    start_on_request: bool = False
    """Hold time at 0 after start-up, publishing only /clock (no samples, so no node can act yet),
    until ~/start is called: the supervisor calls it once every listener hears every publisher,
    so that the episode's first samples and the policy's first action reach all of them."""
    publish_model_signs: bool = True
    """Raw mode: also publish the skin model's clean signs on /sim/reskin/model_tactile (for comparison)."""
    lockstep: bool = False
    """Wait at every 1/20 s control boundary for the command stamped with it (the first one up to
    60 s, then up to lockstep_timeout_s): the policy sees every step even as fast as possible."""
    lockstep_timeout_s: float = 1.0
    """Wall seconds to wait for a command at a boundary before stepping on (counted in diagnostics)."""
    encoder_ticks: bool = True
    """Publish joint positions in whole encoder ticks (C.RAD_PER_TICK, 8.9e-5 rad), as the Allegro's CAN
    position reports carry them (hw.allegro_can); False: the simulator's exact angles."""
    command_timing: str = "arrival"
    """"arrival": a command acts from the step after it arrives (the robot's driver). "stamp": from
    the first step starting at or after its stamp (a replay of recorded targets; queued, in order)."""
    mocap_noise: bool = True
    """Add motion-capture white noise to /object/pose (sim.sensor_effects.MocapNoise: 0.1 mm and 2 mrad per
    axis; seeded by `seed`), as the robot's mocap sends it; False: the simulator's exact pose."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (0.0 <= float(self.real_time_factor) <= 100.0):
            raise ValueError(f"real_time_factor must be in [0, 100] (0 = as fast as possible), got {self.real_time_factor}")
        if not (0.0 < float(self.lockstep_timeout_s) <= 60.0):
            raise ValueError(f"lockstep_timeout_s must be in (0, 60] s, got {self.lockstep_timeout_s}")
        if self.command_timing not in ("arrival", "stamp"):
            raise ValueError(f"command_timing must be 'arrival' or 'stamp', got {self.command_timing!r}")
        if not (0.0 <= float(self.start_paused_s) <= 60.0):
            raise ValueError(f"start_paused_s must be in [0, 60] s, got {self.start_paused_s}")


def _world_config(cfg: SimNodeConfig) -> WorldConfig:
    import dataclasses
    return WorldConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(WorldConfig)})


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_node")
        self.cfg = declare_config(self, SimNodeConfig)
        self.world = World(_world_config(self.cfg))
        raw = self.cfg.tactile_mode == "raw"
        self.pub_js = self.create_publisher(JointState, C.TOPIC_JOINT_STATES, SENSOR_QOS)
        self.pub_tac = self.create_publisher(PointCloud2, C.TOPIC_RESKIN_RAW if raw else C.TOPIC_RESKIN_TACTILE, SENSOR_QOS)
        self.pub_model = (self.create_publisher(PointCloud2, TOPIC_MODEL_SIGNS, SENSOR_QOS)
                          if raw and self.cfg.publish_model_signs else None)
        self.pub_pose = self.create_publisher(PoseStamped, C.TOPIC_OBJECT_POSE, SENSOR_QOS)
        self.pub_clock = self.create_publisher(Clock, C.TOPIC_CLOCK, DEFAULT_QOS)
        self.pub_target = self.create_publisher(JointState, C.TOPIC_JOINT_TARGET, TARGET_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, C.TOPIC_DIAGNOSTICS, DEFAULT_QOS)
        self._timed = self.cfg.command_timing == "stamp"
        self._queue: deque[tuple[float, np.ndarray]] = deque()   # command_timing "stamp": (stamp s, q), in order
        self.create_subscription(JointState, C.TOPIC_JOINT_CMD, self._on_cmd, TARGET_QOS if self._timed else COMMAND_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self._start_req = threading.Event()
        self.create_service(Trigger, "~/start", self._on_start)
        self._lock = threading.Lock()
        self._cmd: np.ndarray | None = None
        self._cmd_stamp = -np.inf           # newest command stamp, s (lockstep)
        self._cmd_event = threading.Event()
        self._lockstep_timeouts = 0
        self._last_msgs: dict = {}          # publisher -> last message (lockstep start-up re-send)
        self._bad_cmds = 0
        self._last_bad = ""
        self._reset_req = threading.Event()
        self._reset_done = threading.Event()
        self._stop = threading.Event()
        self._clock_base = 0.0  # sim time of earlier episodes: /clock never goes backwards
        self._counts = {"joint_states": 0, "tactile": 0, "pose": 0, "cmds": 0}
        self._mocap = MocapNoise() if self.cfg.mocap_noise else None
        self._mocap_rng = np.random.default_rng([int(self.cfg.seed), 2])
        self._step_s: deque[float] = deque(maxlen=600)
        self._overruns = 0
        g = self.world.grasp
        self.get_logger().info(
            f"sim_node: object {self.cfg.object} tilt {self.cfg.tilt_deg} deg, {self.cfg.tactile_mode} mode, "
            f"grasp {self.cfg.initial_grasp}{' touching ' + ','.join(g.touching) if g else ''}, "
            f"real_time_factor {self.cfg.real_time_factor}"
            f"{', overlay ' + self.cfg.overlay if self.cfg.overlay else ''}")
        self._thread = threading.Thread(target=self._run, name="sim_physics", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------------------------- executor
    def _on_cmd(self, msg: JointState) -> None:
        try:
            q = joint_vector(msg, "position")
        except JointOrderError as e:
            with self._lock:
                self._bad_cmds += 1
                self._last_bad = str(e)
            self.get_logger().warning(f"ignoring joint command: {e}", throttle_duration_sec=2.0)
            return
        with self._lock:
            if self._timed:
                self._queue.append((seconds_from_stamp(msg.header.stamp), q))
            else:
                self._cmd = q
            self._counts["cmds"] += 1
            self._cmd_stamp = max(self._cmd_stamp, seconds_from_stamp(msg.header.stamp))
        self._cmd_event.set()

    def _on_start(self, request, response):
        response.success = True
        response.message = ("already started" if self._start_req.is_set() or not self.cfg.start_on_request
                            else "starting the simulation")
        if not self._start_req.is_set() and self.cfg.start_on_request:
            self.get_logger().info("~/start: starting the simulation")
        self._start_req.set()
        return response

    def _on_reset(self, request, response):
        self._reset_done.clear()
        self._reset_req.set()
        ok = self._reset_done.wait(10.0)
        response.success = bool(ok)
        response.message = (f"episode {self.world.episode} started at sim time {self._clock_base:.3f} s"
                            if ok else "physics thread did not reset within 10 s")
        return response

    # ---------------------------------------------------------------------------------- physics
    def _publish(self, tick, t_ros: float) -> None:
        stamp = stamp_from_seconds(t_ros)
        if tick.tactile is not None:
            s = tick.tactile
            msg = raw_cloud(stamp, s.field, s.temperature) if s.field is not None else tactile_cloud(stamp, s.signs)
            self.pub_tac.publish(msg)
            self._last_msgs[self.pub_tac] = msg
            if self.pub_model is not None:
                self.pub_model.publish(tactile_cloud(stamp, s.clean_signs))
            self._counts["tactile"] += 1
        if tick.pose is not None:
            if self._mocap is not None:   # what the robot's motion capture would report
                tick.pose = self._mocap.apply(tick.pose, self._mocap_rng)
            p = PoseStamped()
            p.header.stamp = stamp
            p.header.frame_id = C.FRAME_WORLD
            p.pose.position.x, p.pose.position.y, p.pose.position.z = (float(v) for v in tick.pose.pos)
            x, y, z, w = (float(v) for v in wxyz_to_xyzw(tick.pose.quat))
            p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w = x, y, z, w
            self.pub_pose.publish(p)
            self._last_msgs[self.pub_pose] = p
            self._counts["pose"] += 1
        # Joint state, then /clock, last: the policy ticks on the first of them that reaches a
        # control boundary, and finds every other sample stamped with this step already sent.
        j = tick.joints
        q = ticks_to_rad(rad_to_ticks(j.q)) if self.cfg.encoder_ticks else j.q   # the encoder's resolution
        js = joint_state_msg(stamp, q, j.qd, j.tau)
        self.pub_js.publish(js)
        self._counts["joint_states"] += 1
        clock = Clock(clock=stamp)
        self.pub_clock.publish(clock)
        self._last_msgs[self.pub_js], self._last_msgs[self.pub_clock] = js, clock

    def _publish_target(self) -> None:
        """The held targets, stamped with the sim time from which they act (the next step's start)."""
        t = self.world.target
        self.pub_target.publish(joint_state_msg(stamp_from_seconds(self._clock_base + self.world.time),
                                                t, np.zeros_like(t), np.zeros_like(t)))

    def _run(self) -> None:
        """Step, publish, sleep to the next deadline; resynchronise after a stall of > 0.1 s."""
        rtf = float(self.cfg.real_time_factor)
        period = self.world.dt / rtf if rtf > 0 else 0.0
        # Hold time at 0 while subscribers connect: publish the start state at t = 0 meanwhile.
        t_end_pause = time.monotonic() + self.cfg.start_paused_s
        while not self._stop.is_set() and (time.monotonic() < t_end_pause or
                                           (self.cfg.start_on_request and not self._start_req.is_set())):
            self.pub_clock.publish(Clock(clock=stamp_from_seconds(0.0)))
            time.sleep(0.05)
        if self.cfg.lockstep and self._timed:
            # "stamp" (a replay: every command is known beforehand): the commands before the first
            # control boundary are here before the first step, as at every later boundary
            self._wait_for_command(self._clock_base + self.world.time)
        deadline = time.monotonic()
        last_diag = deadline
        last_counts = dict(self._counts)
        while not self._stop.is_set():
            if self._reset_req.is_set():
                self._clock_base += self.world.time
                self.world.reset()
                with self._lock:
                    self._cmd = None
                    self._queue.clear()
                self._reset_req.clear()
                self._reset_done.set()
            with self._lock:
                cmd, self._cmd = self._cmd, None
                # command_timing "stamp": the newest queued command stamped at or before this step's start
                while self._queue and self._queue[0][0] <= self._clock_base + self.world.time + STAMP_TOL_S:
                    cmd = self._queue.popleft()[1]
            if cmd is not None:
                self.world.set_target(cmd)  # joint_vector already rejected non-finite values
            if cmd is not None or self.world.n_step % C.SUBSTEPS == 0:
                self._publish_target()   # on every change and at every control boundary (t = 0 included)
            t0 = time.perf_counter()
            tick = self.world.step()
            try:
                self._publish(tick, self._clock_base + tick.joints.t)
            except Exception:  # the context was shut down under us (SIGINT): stop quietly
                if self._stop.is_set() or not self.context.ok():
                    return
                raise
            self._step_s.append(time.perf_counter() - t0)
            if self.cfg.lockstep and tick.step % C.SUBSTEPS == 0:
                self._wait_for_command(self._clock_base + tick.joints.t)
                deadline = max(deadline, time.monotonic())
            now = time.monotonic()
            if now - last_diag >= 1.0:
                self._diagnostics(now - last_diag, last_counts)
                last_diag, last_counts = now, dict(self._counts)
            if period > 0:
                deadline += period
                delay = deadline - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.1:
                    self._overruns += 1
                    deadline = time.monotonic()

    def _wait_for_command(self, t_boundary: float) -> None:
        """Lockstep: block until a command stamped >= t_boundary (sim s) arrives, or time out."""
        # Before the first command the policy may still be loading: wait longer for it.
        first = not np.isfinite(self._cmd_stamp)
        give_up = time.monotonic() + (LOCKSTEP_FIRST_WAIT_S if first else self.cfg.lockstep_timeout_s)
        next_resend = time.monotonic() + 0.2
        while not self._stop.is_set():
            with self._lock:
                # "stamp": every command stamped before the next boundary is here once one stamped at it is
                if self._cmd_stamp >= t_boundary + (1.0 / C.POLICY_HZ if self._timed else 0.0) - 1e-6:
                    return
            now = time.monotonic()
            if now >= give_up:
                self._lockstep_timeouts += 1
                return
            if first and now >= next_resend:
                # Nodes that start after the world (best-effort topics, no history) would never
                # see a sample while time stands still: re-send the latest ones, same stamps.
                for pub, msg in list(self._last_msgs.items()):
                    pub.publish(msg)
                next_resend = now + 0.2
            self._cmd_event.wait(0.005)
            self._cmd_event.clear()

    def _diagnostics(self, span: float, last: dict) -> None:
        rates = {k: (self._counts[k] - last[k]) / span for k in self._counts}
        steps = np.asarray(self._step_s) * 1e3
        with self._lock:
            bad, last_bad = self._bad_cmds, self._last_bad
        st = DiagnosticStatus(name="sim_node: world", hardware_id=f"mujoco:{self.cfg.object}")
        st.level = DiagnosticStatus.OK if bad == 0 and self._overruns == 0 else DiagnosticStatus.WARN
        st.message = "running" if st.level == DiagnosticStatus.OK else (
            f"{bad} bad joint commands (last: {last_bad})" if bad else f"{self._overruns} pacing overruns")
        values = {f"rate_{k}_hz": f"{v:.1f}" for k, v in rates.items()}
        values.update(sim_time_s=f"{self._clock_base + self.world.time:.3f}", episode=str(self.world.episode),
                      step_ms_p50=f"{np.percentile(steps, 50):.3f}" if steps.size else "nan",
                      step_ms_p99=f"{np.percentile(steps, 99):.3f}" if steps.size else "nan",
                      overruns=str(self._overruns), bad_commands=str(bad),
                      lockstep_timeouts=str(self._lockstep_timeouts))
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = stamp_from_seconds(self._clock_base + self.world.time)
        self.pub_diag.publish(arr)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


def main(args=None) -> int:
    from iht_ros.rosutil import run_node
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
