"""replay_node: a recording's joint commands sent again, in policy_node's place (`sim_graph --replay`).

Reads the bag's held targets, /sim/joint_target (stamped from the physics step they acted: a
simulator's bag), or else its /allegro/joint_cmd (stamped by their sender: a robot's bag), adds the
target held at every 1/20 s control boundary, and publishes them on /allegro/joint_cmd with their
recorded stamps (reliable, depth 100), each as soon as sim_node's /clock is within `lead_s` of
it, and none before sim_node's subscription is matched. sim_node runs with command_timing
"stamp" and lockstep: every command acts from the first step starting at or after its stamp,
and the world waits before its first step and at each boundary for the next boundary's command,
so the replay is the same whatever the machine's load. Logs "replay done: N commands up
to T s" once the last one is sent.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from tactile_iht import constants as C
from iht_ros.rosutil import TARGET_QOS, declare_config, joint_state_msg, seconds_from_stamp, stamp_from_seconds


@dataclass
class ReplayConfig:
    bag: str = ""
    """rosbag2 directory / .mcap whose commands are replayed (required)."""
    lead_s: float = 0.1
    """Send each command when /clock is this close to its stamp (>= one control period: lockstep waits for it)."""

    def __post_init__(self) -> None:
        if not self.bag:
            raise ValueError("bag: the recording to replay is required")
        if not (1.0 / C.POLICY_HZ <= float(self.lead_s) <= 10.0):
            raise ValueError(f"lead_s must be in [{1.0 / C.POLICY_HZ:g}, 10] s, got {self.lead_s}")


def command_timeline(path: str) -> tuple[np.ndarray, np.ndarray, str]:
    """(stamps s (sim time, as recorded), targets (N, 16) CAN order, source topic): the recorded
    targets in stamp order, the last of equal stamps kept, and the held target at every control
    boundary from the first stamp to the last (so that the lockstep world never waits in vain)."""
    from tactile_iht.io import read_bag
    bag = read_bag(path, require=[C.TOPIC_JOINT_CMD])
    src = C.TOPIC_JOINT_TARGET if C.TOPIC_JOINT_TARGET in bag and len(bag.joints(C.TOPIC_JOINT_TARGET)) else C.TOPIC_JOINT_CMD
    js = bag.joints(src)
    if not len(js):
        raise ValueError(f"{path}: no {src} messages to replay")
    q = np.asarray(js.position, float)
    if js.names and list(js.names) != list(C.JOINT_NAMES):
        order = [list(js.names).index(n) for n in C.JOINT_NAMES]
        q = q[:, order]
    ns = np.asarray(js.stamp_ns, np.int64)
    k = np.argsort(ns, kind="stable")
    ns, q = ns[k], q[k]
    last = np.r_[ns[1:] != ns[:-1], True]
    ns, q = ns[last], q[last]
    period_ns = int(round(1e9 / C.POLICY_HZ))
    bounds = np.arange(-(-ns[0] // period_ns) * period_ns, ns[-1] + 1, period_ns, dtype=np.int64)
    bounds = bounds[~np.isin(bounds, ns)]
    held = q[np.clip(np.searchsorted(ns, bounds, side="right") - 1, 0, len(ns) - 1)]
    all_ns = np.concatenate([ns, bounds])
    order = np.argsort(all_ns, kind="stable")
    return all_ns[order] * 1e-9, np.vstack([q, held])[order], src


class ReplayNode(Node):
    def __init__(self) -> None:
        super().__init__("replay_node")
        self.cfg = declare_config(self, ReplayConfig)
        self.t, self.q, src = command_timeline(self.cfg.bag)
        self.next = 0
        self._matched = False
        self.pub = self.create_publisher(JointState, C.TOPIC_JOINT_CMD, TARGET_QOS)
        self.create_subscription(Clock, C.TOPIC_CLOCK, self._on_clock, 10)
        self.get_logger().info(f"replaying {len(self.t)} commands ({src} + held targets at the control boundaries) "
                               f"from {self.cfg.bag}, {self.t[0]:.3f}-{self.t[-1]:.3f} s")

    def _sim_node_listens(self) -> bool:
        """sim_node's command subscription is matched with this publisher. Commands are volatile:
        one sent before the match is lost to sim_node, and under load the first window's were (a
        --replay bag left the recording at step 8 by 14 mrad)."""
        if not self._matched:
            subs = self.get_subscriptions_info_by_topic(C.TOPIC_JOINT_CMD)
            self._matched = (any(s.node_name == "sim_node" for s in subs)
                             and self.pub.get_subscription_count() >= len(subs))
        return self._matched

    def _on_clock(self, msg: Clock) -> None:
        if not self._sim_node_listens():
            return
        now = seconds_from_stamp(msg.clock)
        zero = np.zeros(C.NUM_JOINTS)
        while self.next < len(self.t) and self.t[self.next] <= now + self.cfg.lead_s:
            self.pub.publish(joint_state_msg(stamp_from_seconds(float(self.t[self.next])), self.q[self.next], zero, zero))
            self.next += 1
            if self.next == len(self.t):
                self.get_logger().info(f"replay done: {len(self.t)} commands up to {self.t[-1]:.3f} s")


def main(args=None) -> int:
    from iht_ros.rosutil import run_node
    # a stop never lands inside the executor's take of a /clock message while the context shuts
    # down (a fresh-clone run's replay_node exited 1 there: pybind "Unable to convert call argument")
    return run_node(ReplayNode, args, deferred_stop=True)


if __name__ == "__main__":
    raise SystemExit(main())
