"""Bag I/O without ROS: a rosbag2 (MCAP) writer for serialized messages and a reader that
decodes the contract's topics into numpy time series.

Writing (the recorder node passes ``rclpy.serialization.serialize_message`` bytes)::

    from tactile_iht.io import BagWriter, qos_dict
    with BagWriter("runs/bag_01", custom_data={"policy": "s3_axis"}) as w:
        w.add_topic("/allegro/joint_states", "sensor_msgs/msg/JointState",
                    [qos_dict(reliability="best_effort", depth=5)])
        w.write("/allegro/joint_states", cdr_bytes, log_time_ns)

Reading::

    from tactile_iht.io import read_bag
    bag = read_bag("runs/bag_01", require=["/object/pose"])
    bag.pose().position           # (N, 3) m, world frame
    bag.joints().position         # (N, 16) rad, contract joint order (by name)
    bag.cloud("/reskin/raw").field("bx", "by", "bz")   # (N, 16, 3) T
    bag.partial, bag.problems     # damage found while reading
    verify_bag("runs/bag_01")     # [] when metadata.yaml, the MCAP summary, indexes and records agree

Errors: :class:`BagError` (base, a ValueError), :class:`BagCorruptError`,
:class:`MissingTopicError`, :class:`UnknownTypeError`; writing: :class:`BagWriteError` (an interrupted
write left the bag unfinished).
"""
from .reader import (Bag, BagCorruptError, BagError, MissingTopicError, TopicInfo, UnknownTypeError,
                     iter_messages, read_bag, verify_bag)
from .series import CloudSeries, ClockSeries, DiagnosticsSeries, DiagStatus, JointSeries, PoseSeries, Series
from .types import TOPIC_TYPES, message_definition, type_hash
from .writer import BagWriteError, BagWriter, qos_dict

__all__ = ["Bag", "BagCorruptError", "BagError", "BagWriteError", "BagWriter", "ClockSeries", "CloudSeries", "DiagStatus",
           "DiagnosticsSeries", "JointSeries", "MissingTopicError", "PoseSeries", "Series", "TOPIC_TYPES",
           "TopicInfo", "UnknownTypeError", "iter_messages", "message_definition", "qos_dict", "read_bag",
           "type_hash", "verify_bag"]
