"""policy_node: the 20 Hz tactile in-hand translation policy (tactile_iht.policy.PolicyRuntime).

Subscribes /allegro/joint_states and /reskin/tactile (latest sample of each), publishes
/allegro/joint_cmd (position targets by joint name), /policy/action (raw action, CAN names) and
/policy/extrinsics (z_hat, names z_0..), and /diagnostics (1 Hz: step time, input ages, holds).

Phases: wait for both inputs -> ramp the command linearly from the measured pose to the
checkpoint's initial pose (`ramp_s`, then `settle_s` holding it) -> run the policy. A stale input
(no sample within `stale_s`) or a non-finite network output holds the last target, is counted in
diagnostics, and the policy resumes when fresh inputs return. The loop is a timer on the node's
clock, so with use_sim_time it follows /clock (real time or faster). With `lockstep` (the
simulation's lockstep mode) the joint state stamped at each control boundary starts the tick
instead: /clock can run ahead of the sample queues, and a tick it started would see the samples
of an earlier step.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2

from tactile_iht import constants as C
from iht_ros.rosutil import (COMMAND_QOS, DEFAULT_QOS, SENSOR_QOS, JointOrderError,
                                 cloud_fields,
                                 declare_config, joint_state_msg, joint_vector, seconds_from_stamp, set_process_scheduling,
                                 stamp_from_seconds)
from tactile_iht.tactile.skin import MODALITY_HAS_TACTILE

from .ramp import Ramp, default_checkpoint_path

TACTILE_FIELDS = ("sx", "sy", "sz")


@dataclass
class PolicyNodeConfig:
    """policy_node parameters."""

    checkpoint: str = ""
    """Path of the policy checkpoint (.pt, torch weights-only); "" = the packaged tactile_iht/data/policies/s3_axis.pt."""
    modality: str = ""
    """Tactile modality this deployment provides/expects; "" = accept the checkpoint's."""
    history: int = 0
    """History length this deployment expects; 0 = accept the checkpoint's."""
    goal_m: float = 0.0
    """Goal: how far to move the object along the translation axis from where it is when the policy
    starts, m (training drew 0.03-0.10 with the object's centre ending on the pad); 0 = the
    checkpoint's default (PolicySpec.goal, 0.04)."""
    rate_hz: float = C.POLICY_HZ
    """Control rate, Hz; must equal the checkpoint's control rate."""
    ramp_s: float = 2.0
    """Seconds to move the command from the measured pose to the policy's initial pose."""
    settle_s: float = 0.5
    """Seconds to hold the initial pose before the policy starts."""
    stale_s: float = 0.1
    """An input older than this (s, node clock minus message stamp) holds the last target."""
    tactile_topic: str = C.TOPIC_RESKIN_TACTILE
    """Tactile signs topic (PointCloud2 with fields sx, sy, sz)."""
    stats_path: str = ""
    """If set, write per-tick timing (JSON) here at shutdown (benchmarks)."""
    lockstep: bool = False
    """Tick on the joint state stamped at each control boundary, not on the clock (sim_node
    lockstep, which waits at the boundary for this command): every tick sees its own step's samples."""
    realtime_priority: int = 0
    """SCHED_FIFO priority (1-99) of every thread of the node; 0 = normal scheduling."""
    nice: int = 0
    """Added to the niceness of every thread of the node, DDS's included, when realtime_priority is 0.
    Negative values need CAP_SYS_NICE (else one warning); docs/sim_graph.md "Stale inputs"."""

    def __post_init__(self) -> None:
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError(f"realtime_priority must be 0..99 (0 = normal scheduling), got {self.realtime_priority}")
        if not -20 <= self.nice <= 19:
            raise ValueError(f"nice must be in [-20, 19], got {self.nice}")
        if not (1.0 <= float(self.rate_hz) <= 200.0):
            raise ValueError(f"rate_hz must be in [1, 200] Hz, got {self.rate_hz}")
        for name, hi in (("ramp_s", 30.0), ("settle_s", 30.0)):
            if not (0.0 <= float(getattr(self, name)) <= hi):
                raise ValueError(f"{name} must be in [0, {hi:g}] s, got {getattr(self, name)}")
        if not (0.0 < float(self.stale_s) <= 5.0):
            raise ValueError(f"stale_s must be in (0, 5] s, got {self.stale_s}")
        if not (0.0 <= float(self.goal_m) <= 0.15):
            raise ValueError(f"goal_m must be in [0, 0.15] m (0 = the checkpoint's default), got {self.goal_m}")
        if int(self.history) < 0:
            raise ValueError(f"history must be >= 0 (0 = the checkpoint's), got {self.history}")


class NoDefaultCheckpoint(ValueError):
    """No checkpoint parameter and no packaged default: the node idles and says so."""


def load_runtime(cfg: PolicyNodeConfig):
    """The runtime for cfg.checkpoint (or the packaged default), checked against cfg. Raises
    ValueError naming the problem (missing/corrupt file, modality/history/rate mismatch)."""
    from tactile_iht.policy import PolicyRuntime
    path = Path(cfg.checkpoint) if cfg.checkpoint else default_checkpoint_path()
    if not cfg.checkpoint and not path.is_file():
        raise NoDefaultCheckpoint(f"no checkpoint given and the packaged default {path} does not exist; "
                                  "pass -p checkpoint:=/path/to/policy.pt")
    rt = PolicyRuntime.from_checkpoint(path)  # CheckpointError is a ValueError
    try:
        rt.check_compatible(modality=cfg.modality or None, history=int(cfg.history) or None)
    except ValueError as e:
        raise ValueError(f"checkpoint {path} does not match this deployment: {e}") from None
    if abs(rt.spec.control_hz - float(cfg.rate_hz)) > 1e-9:
        raise ValueError(f"checkpoint {path} was trained at {rt.spec.control_hz} Hz but rate_hz is {cfg.rate_hz} Hz")
    if float(cfg.goal_m) > 0.0:
        rt.set_goal((float(cfg.goal_m), 0.0, 0.0))
    return rt, path


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy_node")
        self.cfg = declare_config(self, PolicyNodeConfig)
        import torch
        torch.set_num_threads(1)  # one small MLP: extra threads only fight the sim for the cores
        if rt_error := set_process_scheduling(self.cfg.realtime_priority, self.cfg.nice):
            self.get_logger().warning(rt_error)
        self.pub_diag = self.create_publisher(DiagnosticArray, C.TOPIC_DIAGNOSTICS, DEFAULT_QOS)
        try:
            self.rt, self.ckpt_path = load_runtime(self.cfg)
        except NoDefaultCheckpoint as e:
            # Like a driver without its device: stay up, command nothing, report why (an explicit
            # checkpoint that is missing or wrong stops the node instead).
            self.rt, self.ticks, self.missing = None, [], str(e)
            self.get_logger().error(f"{e}; not commanding the hand")
            self.create_timer(1.0, self._diagnostics_idle)
            return
        self.needs_tactile = MODALITY_HAS_TACTILE[self.rt.modality]
        # Warm-up: torch's first call is many times slower than the rest; pay it now, not at the
        # first control tick (the histories are filled again from real readings at that tick).
        self.rt.reset(self.rt.initial_pose, np.zeros((C.NUM_TAXELS, 3), np.float32))
        self.rt.step(self.rt.initial_pose, np.zeros((C.NUM_TAXELS, 3), np.float32))
        self.rt.target = None
        self.pub_cmd = self.create_publisher(JointState, C.TOPIC_JOINT_CMD, COMMAND_QOS)
        self.pub_act = self.create_publisher(JointState, C.TOPIC_POLICY_ACTION, SENSOR_QOS)
        self.pub_z = self.create_publisher(JointState, C.TOPIC_POLICY_EXTRINSICS, SENSOR_QOS)
        self.create_subscription(JointState, C.TOPIC_JOINT_STATES, self._on_joints, SENSOR_QOS)
        self.create_subscription(PointCloud2, self.cfg.tactile_topic, self._on_tactile, SENSOR_QOS)
        self.q: np.ndarray | None = None
        self.q_msg: JointState | None = None
        self.tac_msg: PointCloud2 | None = None
        self.q_t = self.tac_t = -np.inf
        self.tac = np.zeros((C.NUM_TAXELS, 3), np.float32)
        self.names_checked = False
        self.phase = "wait_inputs"
        self.ramp: Ramp | None = None
        self.target: np.ndarray | None = None
        self.t_run0 = None
        self.holds = {"stale": 0, "nonfinite": 0}
        self.hold_reason = ""
        self.ticks: list[tuple] = []  # (wall tick, step ms, tick->publish ms, joint age s, tactile age s, held)
        # The loop runs once per 1/rate boundary of the node's clock (sim time under use_sim_time).
        # The boundary is checked on every joint state (300 Hz) and by a timer at the rate, so a
        # tick late by the executor is run at the next chance rather than skipped by the timer.
        self.last_k = -1
        if not self.cfg.lockstep:
            self.create_timer(1.0 / self.cfg.rate_hz, self._maybe_tick)
        self.create_timer(1.0, self._diagnostics)
        self.get_logger().info(f"policy_node: {self.ckpt_path} ({self.rt.modality}, history {self.rt.spec.history}), "
                               f"{self.cfg.rate_hz} Hz, ramp {self.cfg.ramp_s} s")

    # ------------------------------------------------------------------------------- inputs
    def _on_joints(self, msg: JointState) -> None:
        if not self.names_checked:
            # The contract is the name (order free): the checkpoint's joints must be what the hand publishes.
            if set(msg.name) != set(self.rt.spec.joint_names):
                try:
                    self.rt.check_compatible(joint_names=list(msg.name))
                except ValueError as e:
                    raise ValueError(f"checkpoint {self.ckpt_path} does not match {C.TOPIC_JOINT_STATES}: {e}") from None
            self.names_checked = True
        # Decoded at the tick, not here: 300 Hz of by-name reading would cost more than the policy.
        self.q_msg = msg
        self.q_t = seconds_from_stamp(msg.header.stamp)
        # A joint state stamped at a control boundary starts that tick even before /clock says so
        # (in lockstep the simulation waits for this command at the boundary, and only it does).
        self._maybe_tick(self.q_t)

    def _on_tactile(self, msg: PointCloud2) -> None:
        self.tac_t = seconds_from_stamp(msg.header.stamp)
        self.tac_msg = msg

    def _read_tactile(self) -> None:
        msg = self.tac_msg
        if msg is None:
            return
        self.tac_msg = None
        try:
            signs = cloud_fields(msg, TACTILE_FIELDS)
        except ValueError as e:
            raise ValueError(f"{self.cfg.tactile_topic} does not carry tactile signs the policy can read: {e}") from None
        if signs.shape != (C.NUM_TAXELS, 3):
            raise ValueError(f"{self.cfg.tactile_topic} has {signs.shape[0]} taxels, the policy expects {C.NUM_TAXELS}")
        self.tac = signs.astype(np.float32)

    # ------------------------------------------------------------------------------- loop
    def _publish_cmd(self, stamp, target: np.ndarray) -> None:
        self.pub_cmd.publish(joint_state_msg(stamp, target))

    def _maybe_tick(self, at_least: float = -np.inf) -> None:
        # In lockstep only the joint state's stamp counts: the clock may already be at the boundary
        # while this sample's queue still holds the steps before it.
        clock = -np.inf if self.cfg.lockstep else self.get_clock().now().nanoseconds * 1e-9
        now = max(clock, at_least)
        k = int(np.floor(now * self.cfg.rate_hz + 1e-6))
        if k > self.last_k and self._tick(now):
            self.last_k = k

    def _tick(self, now: float) -> bool:
        """One control step at node time `now` (s); commands are stamped with it. False while
        waiting for inputs (the same boundary is tried again when the next sample arrives)."""
        w0 = time.perf_counter()
        stamp = stamp_from_seconds(now)
        age_q, age_t = now - self.q_t, (now - self.tac_t) if self.needs_tactile else 0.0
        fresh = age_q <= self.cfg.stale_s and age_t <= self.cfg.stale_s
        bad_q = ""
        if self.q_msg is not None:
            try:
                self.q = joint_vector(self.q_msg, "position", self.rt.spec.joint_names)
            except JointOrderError as e:  # e.g. a non-finite reading: hold, as for a stale one
                bad_q, fresh = str(e), False
            self.q_msg = None
        self._read_tactile()
        held = False
        step_ms = float("nan")
        if self.phase == "wait_inputs":
            if self.q is None or not fresh:
                return False
            self.ramp = Ramp(self.q, self.rt.initial_pose, now, self.cfg.ramp_s, self.cfg.settle_s)
            self.phase = "ramp"
            self.get_logger().info(f"inputs present: ramping to the policy's initial pose over {self.cfg.ramp_s} s")
        if self.phase == "ramp":
            self.target = self.ramp.at(now)
            self._publish_cmd(stamp, self.target)
            if self.ramp.done(now):
                self.phase = "run"
                self.t_run0 = now
                self.get_logger().info("ramp done: policy running")
            return True
        # phase run
        if not fresh:
            held = True
            self.holds["stale"] += 1
            self.hold_reason = (f"bad joint state: {bad_q}" if bad_q else
                                f"stale input: joint state {age_q * 1e3:.0f} ms, tactile {age_t * 1e3:.0f} ms old")
            self.get_logger().warning(f"holding the last target: {self.hold_reason}", throttle_duration_sec=1.0)
        else:
            if self.rt.target is None:
                self.rt.reset(self.q, self.tac)
                self.rt.target = self.target.copy()  # continue from the ramp's end, not the measured pose
            s0 = time.perf_counter()
            res = self.rt.step(self.q, self.tac)
            step_ms = (time.perf_counter() - s0) * 1e3
            ok = bool(np.all(np.isfinite(res.target)) and np.all(np.isfinite(res.action)))
            if ok:
                self.target = res.target
                self.hold_reason = ""
            else:
                held = True
                self.holds["nonfinite"] += 1
                self.rt.target = self.target.copy()  # the integrator must not carry NaN forward
                self.hold_reason = "non-finite policy output"
                self.get_logger().warning("holding the last target: non-finite policy output", throttle_duration_sec=1.0)
        # The command first (the hand waits for it); the analysis topics after the measurement.
        self._publish_cmd(stamp, self.target)
        tick_to_cmd_ms = (time.perf_counter() - w0) * 1e3
        if not held:
            self.pub_act.publish(joint_state_msg(stamp, res.action))
            self.pub_z.publish(joint_state_msg(stamp, res.z_hat, names=C.EXTRINSICS_NAMES[:len(res.z_hat)]))
        self.ticks.append((w0, step_ms, tick_to_cmd_ms, age_q, age_t, held))
        return True

    # ------------------------------------------------------------------------------- reporting
    def _diagnostics(self) -> None:
        recent = self.ticks[-40:]
        arr = np.array([t[1:5] for t in recent], dtype=np.float64).reshape(-1, 4)
        pct = lambda col, p: f"{np.nanpercentile(arr[:, col], p):.3f}" if arr.size and np.isfinite(arr[:, col]).any() else "nan"
        st = DiagnosticStatus(name="policy_node: policy", hardware_id=str(self.ckpt_path))
        st.level = DiagnosticStatus.WARN if self.hold_reason else DiagnosticStatus.OK
        st.message = self.hold_reason or self.phase
        values = dict(phase=self.phase, modality=self.rt.modality, step_ms_p50=pct(0, 50), step_ms_p99=pct(0, 99),
                      tick_to_cmd_ms_p99=pct(1, 99), joint_age_ms_p99=f"{float(pct(2, 99)) * 1e3:.2f}" if arr.size else "nan",
                      tactile_age_ms_p99=f"{float(pct(3, 99)) * 1e3:.2f}" if arr.size else "nan",
                      holds_stale=str(self.holds["stale"]), holds_nonfinite=str(self.holds["nonfinite"]),
                      ticks=str(len(self.ticks)))
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def _diagnostics_idle(self) -> None:
        st = DiagnosticStatus(name="policy_node: policy", level=DiagnosticStatus.ERROR, message=self.missing)
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def close(self) -> None:
        if self.cfg.stats_path and self.rt is not None:
            keys = ("wall_s", "step_ms", "tick_to_cmd_ms", "joint_age_s", "tactile_age_s", "held")
            data = {k: [float(t[i]) for t in self.ticks] for i, k in enumerate(keys)}
            data["holds"] = self.holds
            Path(self.cfg.stats_path).write_text(json.dumps(data))


def main(args=None) -> int:
    from iht_ros.rosutil import run_node
    # SIGINT as a stop request, not a KeyboardInterrupt: raised inside rclpy's take_message it came
    # out as "RuntimeError: Unable to convert call argument '0'" and exit code 1 (a fresh-clone run)
    return run_node(PolicyNode, args, deferred_stop=True)


if __name__ == "__main__":
    raise SystemExit(main())
