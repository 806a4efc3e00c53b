"""Message types of the recorded topics and their definitions, without ROS.

Definitions (the ``ros2msg`` schema text rosbag2 stores in MCAP) and type hashes come from the
rosbags type store for ROS 2 Jazzy, so bags can be written and read without rclpy.
"""
from __future__ import annotations

from functools import lru_cache

from .. import constants as C

JOINT_STATE = "sensor_msgs/msg/JointState"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK = "rosgraph_msgs/msg/Clock"

# The DESIGN.md contract topics plus the policy's two extra outputs, with their types.
TOPIC_TYPES: dict[str, str] = {
    C.TOPIC_RESKIN_RAW: POINT_CLOUD2,
    C.TOPIC_RESKIN_TACTILE: POINT_CLOUD2,
    C.TOPIC_JOINT_STATES: JOINT_STATE,
    C.TOPIC_JOINT_CMD: JOINT_STATE,
    C.TOPIC_OBJECT_POSE: POSE_STAMPED,
    C.TOPIC_DIAGNOSTICS: DIAGNOSTIC_ARRAY,
    C.TOPIC_CLOCK: CLOCK,
    C.TOPIC_POLICY_EXTRINSICS: JOINT_STATE,
    C.TOPIC_POLICY_ACTION: JOINT_STATE,
    C.TOPIC_JOINT_TARGET: JOINT_STATE,
}

# Names a JointState topic is read into by default (columns of the arrays, in this order).
JOINT_NAMES_OF_TOPIC: dict[str, tuple[str, ...]] = {
    C.TOPIC_JOINT_STATES: C.JOINT_NAMES,
    C.TOPIC_JOINT_CMD: C.JOINT_NAMES,
    C.TOPIC_POLICY_ACTION: C.JOINT_NAMES,
    C.TOPIC_JOINT_TARGET: C.JOINT_NAMES,
    C.TOPIC_POLICY_EXTRINSICS: C.EXTRINSICS_NAMES,
}


@lru_cache(maxsize=1)
def typestore():
    """The rosbags type store of ROS 2 Jazzy (all common_interfaces types)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def normalize_type(msgtype: str) -> str:
    """'sensor_msgs/JointState' or 'sensor_msgs/msg/JointState' -> 'sensor_msgs/msg/JointState'."""
    parts = msgtype.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type {msgtype!r} is not of the form 'pkg/msg/Name'")
    return "/".join(parts)


def is_known(msgtype: str) -> bool:
    return normalize_type(msgtype) in typestore().types


def message_definition(msgtype: str) -> str:
    """The concatenated ros2msg definition of a type (what ``ros2 bag`` stores as MCAP schema)."""
    msgtype = normalize_type(msgtype)
    if msgtype not in typestore().types:
        raise ValueError(f"unknown message type {msgtype!r}: not in the ROS 2 Jazzy type store; "
                         "pass its definition text as msgdef")
    text, _ = typestore().generate_msgdef(msgtype, ros_version=2)
    return text


def type_hash(msgtype: str) -> str:
    """The RIHS01 type description hash of a known type ('' when unknown)."""
    msgtype = normalize_type(msgtype)
    if msgtype not in typestore().types:
        return ""
    return typestore().hash_rihs01(msgtype)
