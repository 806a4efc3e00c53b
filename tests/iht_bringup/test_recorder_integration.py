"""recorder_node against a running graph: a publisher process of every contract topic at its
rate (benchmarks/recorder_publisher.py) for >= 10 s, then the bag read back with rosbags and
mcap-ros2-support, message counts checked against what was published, and the evaluation of
the bag checked against the publisher's scripted object motion. Also: SIGTERM leaves a
finalized bag, SIGKILL leaves one readable up to its last chunk."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix

from tactile_iht import constants as C
from tactile_iht.eval.bags import evaluate_bag
from tactile_iht.io import read_bag
from tactile_iht.io.types import typestore

ROOT = Path(__file__).resolve().parents[2]
PUBLISHER = ROOT / "benchmarks" / "recorder_publisher.py"
RECORDER = Path(get_package_prefix("iht_bringup")) / "lib" / "iht_bringup" / "recorder_node"


def _env(tmp_path):
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", HOME=str(tmp_path))


def _record(tmp_path, seconds: float, stop_signal, speed=0.01, extra=()):
    bag = tmp_path / "bag"
    rec = subprocess.Popen([str(RECORDER), "--ros-args", "-p", f"output:={bag}",
                            "-p", "labels:=policy=scripted,object=cylinder,tilt_deg=0", *extra],
                           env=_env(tmp_path), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        counts_file = tmp_path / "counts.json"
        pub = subprocess.run([sys.executable, str(PUBLISHER), "--seconds", str(seconds), "--speed", str(speed),
                              "--counts", str(counts_file)], env=_env(tmp_path), timeout=seconds + 60,
                             capture_output=True, text=True)
        assert pub.returncode == 0, pub.stdout + pub.stderr
        assert "no subscriber" not in pub.stdout, pub.stdout
        time.sleep(1.0)
        assert rec.poll() is None, rec.stdout.read()
        rec.send_signal(stop_signal)
        out, _ = rec.communicate(timeout=20)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    return bag, json.loads(counts_file.read_text()), rec.returncode, out


@pytest.mark.slow
def test_records_every_contract_topic_without_drops(tmp_path):
    bag, pub, rc, out = _record(tmp_path, 10.0, signal.SIGINT)
    assert rc == 0 and "Traceback" not in out, out
    published = pub["counts"]
    assert published[C.TOPIC_JOINT_STATES] == 3001 and published[C.TOPIC_RESKIN_RAW] == 781
    # rosbags: its own metadata.yaml and MCAP parsing
    from rosbags.highlevel import AnyReader
    with AnyReader([bag], default_typestore=typestore()) as r:
        rb_counts = {c.topic: c.msgcount for c in r.connections}
        n_iter = sum(1 for _ in r.messages())
    assert rb_counts == published and n_iter == sum(published.values())
    # mcap-ros2-support: decodes with the schema stored in the file
    from mcap_ros2.reader import read_ros2_messages
    mc: dict[str, int] = {}
    names_ok = True
    for m in read_ros2_messages(str(next(bag.glob("*.mcap")))):
        mc[m.channel.topic] = mc.get(m.channel.topic, 0) + 1
        if m.channel.topic == C.TOPIC_JOINT_STATES:
            names_ok &= list(m.ros_msg.name) == list(C.JOINT_NAMES)
    assert mc == published and names_ok
    # our reader: every scheduled stamp present exactly once (no drops, no duplicates)
    b = read_bag(bag)
    assert not b.partial and b.labels["policy"] == "scripted"
    for topic, n in published.items():
        s = b[topic]
        assert len(s) == n and len(np.unique(s.stamp_ns)) == n, topic
    qos = b.topics[C.TOPIC_JOINT_STATES].qos[0]
    assert qos["reliability"] == "best_effort"  # the publisher's offered QoS, recorded
    assert b.topics[C.TOPIC_JOINT_CMD].qos[0]["reliability"] == "reliable"
    # evaluation against the scripted motion: 1 cm/s along world +y for 10 s
    ev = evaluate_bag(bag)
    m = ev.rollout.metrics
    assert m.success and m.max_distance_m == pytest.approx(0.10, abs=1e-9)
    assert m.avg_velocity_m_s == pytest.approx(0.01, rel=1e-6)
    assert m.duration_s == pytest.approx(10.0, abs=1e-6)
    assert (ev.rollout.policy, ev.rollout.object, ev.rollout.tilt_deg) == ("scripted", "cylinder", 0.0)


@pytest.mark.slow
def test_sigterm_finalizes_and_sigkill_leaves_a_readable_bag(tmp_path):
    (tmp_path / "term").mkdir()
    bag, pub, rc, out = _record(tmp_path / "term", 2.0, signal.SIGTERM)
    assert rc == 0, out
    assert (bag / "metadata.yaml").exists()
    b = read_bag(bag)
    assert not b.partial and len(b.joints()) == pub["counts"][C.TOPIC_JOINT_STATES]
    (tmp_path / "kill").mkdir()
    bag, pub, rc, out = _record(tmp_path / "kill", 3.0, signal.SIGKILL, extra=("-p", "flush_interval_s:=0.5"))
    assert rc == -signal.SIGKILL
    assert not (bag / "metadata.yaml").exists()
    b = read_bag(bag)
    assert b.partial
    # killed 1 s after the publisher stopped: everything was in a flushed chunk
    assert len(b.joints()) == pub["counts"][C.TOPIC_JOINT_STATES]


def test_a_topic_of_the_wrong_type_is_refused_and_the_rest_recorded(tmp_path):
    """/object/pose published as a JointState: named once in the log, not recorded; the bag of
    the other topics is still finalized."""
    code = ("import rclpy, time\n"
            "from sensor_msgs.msg import JointState\n"
            "rclpy.init(); n = rclpy.create_node('wrong')\n"
            "a = n.create_publisher(JointState, '/object/pose', 10)\n"
            "b = n.create_publisher(JointState, '/allegro/joint_cmd', 10)\n"
            "end = time.time() + 4\n"
            "while time.time() < end:\n"
            "    a.publish(JointState()); b.publish(JointState()); time.sleep(0.05)\n")
    rec = subprocess.Popen([str(RECORDER), "--ros-args", "-p", f"output:={tmp_path / 'bag'}"], env=_env(tmp_path),
                           cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        subprocess.run([sys.executable, "-c", code], env=_env(tmp_path), timeout=60, check=True)
        rec.send_signal(signal.SIGINT)
        out, _ = rec.communicate(timeout=20)
    finally:
        if rec.poll() is None:
            rec.kill()
    assert rec.returncode == 0, out
    assert out.count("/object/pose is published as ['sensor_msgs/msg/JointState'], expected "
                     "geometry_msgs/msg/PoseStamped; not recorded") == 1, out
    b = read_bag(tmp_path / "bag")
    assert C.TOPIC_OBJECT_POSE not in b.topics and len(b.joints(C.TOPIC_JOINT_CMD)) > 10
