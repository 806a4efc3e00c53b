"""A stand-in graph: publishes every contract topic at its deployed rate with a scripted object
motion (tactile_iht.io.synth.object_motion: constant speed along world +y) until --seconds
have passed, then writes how many messages it published per topic as JSON.

Used by the recorder integration test and benchmarks/recorder_soak.py. Stamps are the scheduled
times t0 + k / rate (so a missing stamp in a bag is a dropped message).

    python benchmarks/recorder_publisher.py --seconds 10 --counts /tmp/counts.json
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import sys
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState, PointCloud2  # noqa: E402

from tactile_iht import constants as C  # noqa: E402
from tactile_iht.io.synth import object_motion  # noqa: E402
from iht_ros.rosutil import (COMMAND_QOS, DEFAULT_QOS, SENSOR_QOS, joint_state_msg, raw_cloud,  # noqa: E402
                                 stamp_from_seconds, tactile_cloud)

CLOCK_HZ = 100.0
# topic -> (type, QoS, rate Hz)
TOPICS = {
    C.TOPIC_JOINT_STATES: (JointState, SENSOR_QOS, C.PD_HZ),
    C.TOPIC_RESKIN_RAW: (PointCloud2, SENSOR_QOS, C.RESKIN_HZ),
    C.TOPIC_RESKIN_TACTILE: (PointCloud2, SENSOR_QOS, C.RESKIN_HZ),
    C.TOPIC_OBJECT_POSE: (PoseStamped, SENSOR_QOS, C.MOCAP_HZ),
    C.TOPIC_JOINT_CMD: (JointState, COMMAND_QOS, C.POLICY_HZ),
    C.TOPIC_POLICY_ACTION: (JointState, DEFAULT_QOS, C.POLICY_HZ),
    C.TOPIC_POLICY_EXTRINSICS: (JointState, DEFAULT_QOS, C.POLICY_HZ),
    C.TOPIC_DIAGNOSTICS: (DiagnosticArray, DEFAULT_QOS, 1.0),
    C.TOPIC_CLOCK: (Clock, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT), CLOCK_HZ),
}


def make(topic: str, t: float, t0: float, speed: float, counts: dict):
    stamp = stamp_from_seconds(t0 + t)
    q = C.HOME_POSE + 0.1 * np.sin(2 * np.pi * t + np.arange(16))
    if topic == C.TOPIC_JOINT_STATES:
        return joint_state_msg(stamp, q, np.zeros(16), np.zeros(16))
    if topic == C.TOPIC_JOINT_CMD:
        return joint_state_msg(stamp, q)
    if topic == C.TOPIC_POLICY_ACTION:
        return joint_state_msg(stamp, np.sin(t + np.arange(16)))
    if topic == C.TOPIC_POLICY_EXTRINSICS:
        return joint_state_msg(stamp, np.cos(t + np.arange(8)), names=C.EXTRINSICS_NAMES)
    if topic == C.TOPIC_RESKIN_RAW:
        return raw_cloud(stamp, 1e-4 * np.sin(t + np.arange(48)).reshape(16, 3), np.full(16, 30.0))
    if topic == C.TOPIC_RESKIN_TACTILE:
        s = np.sign(np.sin(3 * t + np.arange(48))).reshape(16, 3)
        s[:, 2] = s[:, 2] > 0
        return tactile_cloud(stamp, s)
    if topic == C.TOPIC_OBJECT_POSE:
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, C.FRAME_WORLD
        p = object_motion(np.array([t]), speed)[0]
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
        msg.pose.orientation.w = 1.0
        return msg
    if topic == C.TOPIC_DIAGNOSTICS:
        msg = DiagnosticArray()
        msg.header.stamp = stamp
        msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name="recorder_publisher", message="ok",
                                       values=[KeyValue(key="published", value=str(sum(counts.values())))])]
        return msg
    return Clock(clock=stamp)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="publishing time, s")
    ap.add_argument("--speed", type=float, default=0.01, help="object speed along world +y, m/s")
    ap.add_argument("--counts", default="", help="write {topic: published count} JSON here")
    ap.add_argument("--wait-subscribers", type=float, default=30.0,
                    help="wait up to this long (s) for a subscriber on every topic before publishing")
    ap.add_argument("--wait-topics", nargs="*", default=None,
                    help="the topics whose subscriber to wait for (default: all)")
    args = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node("recorder_publisher")
    pubs = {topic: node.create_publisher(typ, topic, qos) for topic, (typ, qos, _) in TOPICS.items()}
    deadline = time.monotonic() + args.wait_subscribers
    waited = {t: p for t, p in pubs.items() if args.wait_topics is None or t in args.wait_topics}
    while any(p.get_subscription_count() == 0 for p in waited.values()):
        if time.monotonic() > deadline:
            missing = [t for t, p in waited.items() if p.get_subscription_count() == 0]
            print(f"[recorder_publisher] no subscriber on {missing} after {args.wait_subscribers} s", flush=True)
            break
        rclpy.spin_once(node, timeout_sec=0.05)
    time.sleep(0.5)  # let the last subscriptions finish matching
    counts = {t: 0 for t in TOPICS}
    heap = [(0.0, topic) for topic in TOPICS]
    heapq.heapify(heap)
    t0 = time.time()
    start = time.monotonic()
    late = 0.0
    while heap:
        t, topic = heap[0]
        if t > args.seconds:
            heapq.heappop(heap)
            continue
        wait = start + t - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            late = max(late, -wait)
        heapq.heappop(heap)
        pubs[topic].publish(make(topic, t, t0, args.speed, counts))
        counts[topic] += 1
        heapq.heappush(heap, ((counts[topic]) / TOPICS[topic][2], topic))
    time.sleep(0.5)
    summary = {"counts": counts, "t0": t0, "seconds": args.seconds, "speed": args.speed, "max_late_s": late}
    print(json.dumps(summary), flush=True)
    if args.counts:
        with open(args.counts, "w") as f:
            json.dump(summary, f)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
