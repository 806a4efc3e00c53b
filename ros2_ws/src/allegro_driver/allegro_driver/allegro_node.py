"""allegro_node: the Allegro Hand V4 over CAN, as a lifecycle node (configure = bus up, hand info
and a full position set; activate = torque allowed; deactivate = zero torque), with the 300 Hz PD
in a driver core process of its own (tactile_iht.hw.allegro_core; ``driver_process:=false`` runs
it in threads of this process, tactile_iht.hw.allegro_hand). /allegro/joint_cmd (targets by joint name) in,
/allegro/joint_states (rad, rad/s, commanded N*m) out at the PD rate, /diagnostics at 1 Hz.

With auto_configure/auto_activate (defaults) it brings itself up without a lifecycle manager and
retries configure every retry_s while the bus or the hand is missing. Parameter errors (bad gains,
unknown can_interface, ...) stop it at start with a message naming the parameter; no torque is
ever sent before configure succeeded. Every exit path sends zero torque -> System OFF -> period 0.
"""
from __future__ import annotations

import gc
import sys
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import State, TransitionCallbackReturn
from sensor_msgs.msg import JointState

from tactile_iht import constants as C
from tactile_iht.hw.allegro_core import HandProcess, transport_for
from tactile_iht.hw.allegro_hand import (AllegroConfig, AllegroHand, CommandError, ConfigureError, HandState,
                                         apply_realtime)
from iht_ros.rosutil import (COMMAND_QOS, SENSOR_QOS, JointOrderError, declare_config, joint_state_msg,
                                 joint_vector, run_node, stamp_from_seconds)


class AllegroNode(LifecycleNode):
    def __init__(self) -> None:
        super().__init__("allegro_node")
        self.cfg = declare_config(self, AllegroConfig)
        sys.setswitchinterval(self.cfg.gil_switch_interval_s)
        # The executor (this thread, and what it starts) runs one SCHED_FIFO level below the driver's
        # receive and PD threads (they raise themselves to realtime_priority): still above every
        # normal process, but its work (logging, diagnostics, lifecycle) cannot keep the CPU from
        # them. At equal FIFO priority on one CPU it did: the first rclpy log call (~30 ms)
        # delayed a full position set by 28-35 ms right after configure, in every real-time run.
        p = self.cfg.realtime_priority
        rt_error = apply_realtime(p - 1 if p > 1 else p, self.cfg.cpu)   # before any thread starts
        # Driver threads never call rclpy logging (~0.6 ms a call, ~30 ms the first): their messages
        # wait in this queue for the executor. The first call is paid here, before any thread runs.
        self._log_queue: deque[tuple[str, str]] = deque(maxlen=100)
        self.get_logger().info(f"allegro_node on {self.cfg.can_interface}:{self.cfg.can_channel}")
        if rt_error:
            self.get_logger().warning(rt_error)
        if self.cfg.driver_process:   # (started before the freeze below, its pipes' threads too)
            self.hand = HandProcess(self.cfg, on_state=self._publish_state, log=self._log)
        else:
            self.hand = AllegroHand(self.cfg, lambda: transport_for(self.cfg), on_state=self._publish_state,
                                    log=self._log)
        self.state_pub = self.create_publisher(JointState, C.TOPIC_JOINT_STATES, SENSOR_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, C.TOPIC_DIAGNOSTICS, 10)
        self.create_subscription(JointState, C.TOPIC_JOINT_CMD, self._on_cmd, COMMAND_QOS)
        self.create_timer(self.cfg.diagnostics_period_s, self._diagnostics)
        self.create_timer(0.05, self._drain_log)
        self._last_cfg_error = ""
        # Everything allocated so far (rclpy, numpy, mujoco-free imports) leaves the collector's
        # view before any driver thread runs, so a full collection cannot stall the PD thread.
        gc.collect()
        gc.freeze()
        if self.cfg.auto_configure:
            self._auto = self.create_timer(self.cfg.retry_s, self._auto_bringup)
            self._first = self.create_timer(0.05, self._first_bringup)

    def _log(self, level: str, msg: str) -> None:
        self._log_queue.append((level, msg))     # any thread; emitted by _drain_log on the executor

    def _drain_log(self) -> None:
        # one call site per severity: rclpy refuses a call site whose severity changes
        if isinstance(self.hand, HandProcess):
            self.hand.poll_logs()       # the core's lines come over with a call
        lg = self.get_logger()
        while self._log_queue:
            level, msg = self._log_queue.popleft()
            if level == "error":
                lg.error(msg, throttle_duration_sec=2.0)
            elif level == "warn":
                lg.warning(msg, throttle_duration_sec=2.0)
            else:
                lg.info(msg)

    # --- lifecycle -------------------------------------------------------------------------
    def _lifecycle_state(self) -> str:
        return self._state_machine.current_state[1]

    def _first_bringup(self) -> None:
        self._first.cancel()
        self._auto_bringup()

    def _auto_bringup(self) -> None:
        if self._lifecycle_state() == "unconfigured":
            self.trigger_configure()
        if self._lifecycle_state() == "inactive" and self.hand.state == AllegroHand.INACTIVE:
            if self.cfg.auto_activate:
                self.trigger_activate()
            if self._lifecycle_state() in ("inactive", "active"):
                # start-up only: a later deactivate/cleanup through the lifecycle services is not undone
                self._auto.cancel()

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        try:
            self.hand.configure()
        except (OSError, ConfigureError) as e:
            self._last_cfg_error = str(e)
            self.get_logger().error(f"configure failed: {e}; retrying in {self.cfg.retry_s:g} s",
                                    throttle_duration_sec=10.0)
            return TransitionCallbackReturn.FAILURE
        self._last_cfg_error = ""
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        try:
            self.hand.activate()
        except ConfigureError as e:
            self.get_logger().error(f"activate refused: {e}")
            return TransitionCallbackReturn.FAILURE
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self.hand.deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self.hand.cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self.hand.close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: State) -> TransitionCallbackReturn:
        self.hand.close()
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        self.hand.close()
        self._drain_log()

    # --- topics ----------------------------------------------------------------------------
    def _on_cmd(self, msg: JointState) -> None:
        try:
            self.hand.set_command(joint_vector(msg, "position"))
        except (JointOrderError, CommandError) as e:
            self.hand.counters["rejected_commands"] += isinstance(e, JointOrderError)
            self.get_logger().warning(f"rejected joint command: {e}", throttle_duration_sec=1.0)

    def _publish_state(self, s: HandState) -> None:
        if not self.context.ok():      # shutting down (SIGINT/SIGTERM): close() follows, nothing to publish
            return
        try:
            self.state_pub.publish(joint_state_msg(stamp_from_seconds(s.stamp), s.position, s.velocity, s.effort))
        except Exception:
            if self.context.ok():
                raise

    def _diagnostics(self) -> None:
        s = self.hand.stats()
        st = DiagnosticStatus(name=f"{self.get_name()}: Allegro V4 {self.cfg.can_interface}:{self.cfg.can_channel}",
                              hardware_id=str(s.get("serial", self.cfg.can_channel)))
        level, st.message = self.hand.health()
        st.level = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN}.get(level, DiagnosticStatus.ERROR)
        if s["state"] == AllegroHand.UNCONFIGURED:
            st.message = f"not configured: {self._last_cfg_error or 'waiting'}"
        st.values = [KeyValue(key=k, value=(f"{v:.4g}" if isinstance(v, float) else str(v))) for k, v in s.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


def main(args=None) -> int:
    import faulthandler
    faulthandler.enable()          # a crash in a C extension leaves every thread's Python stack in the log
    # SIGINT/SIGTERM are stop requests: close() (zero torque, System OFF, driver threads joined) runs
    # with the context still up, before the node and its publishers are destroyed.
    return run_node(AllegroNode, args, deferred_stop=True)


if __name__ == "__main__":
    raise SystemExit(main())
