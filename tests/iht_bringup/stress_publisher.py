"""Stress publisher for the recorder stop test: publishes /allegro/joint_states and /reskin/raw
(best effort, the sim's QoS) as fast as it can until SIGINT / SIGTERM, so a recorder stopped
beside it is stopped in the middle of a full-rate stream. Prints "publishing" once a
subscriber is matched on both topics.

    python tests/iht_bringup/stress_publisher.py
"""
from __future__ import annotations

import os
import signal
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import JointState, PointCloud2  # noqa: E402

from tactile_iht import constants as C  # noqa: E402
from iht_ros.rosutil import SENSOR_QOS, joint_state_msg, raw_cloud, stamp_from_seconds  # noqa: E402

_stop = False


def _on_signal(signum, frame) -> None:
    global _stop
    _stop = True


def main() -> int:
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("stress_publisher")
    js = node.create_publisher(JointState, C.TOPIC_JOINT_STATES, SENSOR_QOS)
    raw = node.create_publisher(PointCloud2, C.TOPIC_RESKIN_RAW, SENSOR_QOS)
    announced = False
    k = 0
    while not _stop:
        if not announced and js.get_subscription_count() and raw.get_subscription_count():
            print("publishing", flush=True)
            announced = True
        t = time.time()
        stamp = stamp_from_seconds(t)
        js.publish(joint_state_msg(stamp, C.HOME_POSE + 1e-3 * (k % 100), np.zeros(16), np.zeros(16)))
        if k % 3 == 0:
            raw.publish(raw_cloud(stamp, np.full((16, 3), 1e-4 * (k % 7)), np.full(16, 30.0)))
        k += 1
        if not announced:
            time.sleep(0.01)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
