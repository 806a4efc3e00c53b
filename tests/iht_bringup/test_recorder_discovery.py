"""recorder_node's discovery looks at the graph once per topic. It used to look twice (types, then
QoS); when the publisher left in between (the graph stopping node by node) the second look found
none and the recorder ended with "TypeError: cannot unpack non-iterable NoneType object", exit 1,
seen once in a `sim_graph --wire` run. Here the graph is a stub whose publisher is gone after the
first query."""
import os
import types

import pytest
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy


@pytest.fixture
def recorder(tmp_path):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    from iht_bringup.recorder_node import RecorderNode
    rclpy.init(args=["--ros-args", "-p", f"output:={tmp_path / 'bag'}", "-p", "topics:=['/extra/topic']"])
    node = RecorderNode()
    yield node
    node.close()
    node.destroy_node()
    rclpy.shutdown()


def test_a_publisher_that_leaves_during_discovery_is_not_a_crash(recorder):
    pub = types.SimpleNamespace(topic_type="std_msgs/msg/String",
                                qos_profile=QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    calls = []

    def publishers_once(topic):          # the publisher is there for the first look only
        calls.append(topic)
        return [pub] if len(calls) == 1 else []

    recorder.get_publishers_info_by_topic = publishers_once
    recorder._discover()
    assert calls == ["/extra/topic"]      # one look at the graph
    assert "/extra/topic" in recorder._subs   # subscribed with what that look found
