"""ros2 launch iht_bringup hardware_graph.launch.py [reskin_port:=/dev/reskin] [can_channel:=can0]
[checkpoint:=PATH] [record:=false] [viewer:=false] [output:=runs/hardware] [loopback_dds:=true]

The robot graph: reskin_node (serial) -> binarizer_node -> policy_node -> allegro_node (CAN, 300 Hz
PD), with the process list and parameter files of iht_bringup/graph.py (hardware_graph). Device
set-up: docker/README.md (udev rule for the ReSkin board, SocketCAN at 1 Mbit/s). Each launch
records to its own bag, <output>/bag_<UTC time>; an existing bag folder is refused before any
node starts.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from iht_bringup.graph import dds_env, hardware_graph, launch_outputs

ARGS = {
    "reskin_port": ("/dev/reskin", "ReSkin serial device (docker/99-reskin.rules makes /dev/reskin)"),
    "can_channel": ("can0", "SocketCAN interface of the Allegro hand"),
    "checkpoint": ("", "policy checkpoint; empty = the packaged s3_axis.pt"),
    "record": ("false", "run recorder_node (bag in <output>/bag_<UTC time>)"),
    "viewer": ("false", "run viewer_node (rerun, <output>/viewer_<UTC time>.rrd)"),
    "loopback_dds": ("true", "Fast DDS on 127.0.0.1 only (iht_bringup/config/fastdds_loopback.xml); "
                             "false for a graph spread over several machines"),
    "output": ("runs/hardware", "output folder for the bags and .rrd files, one of each per launch"),
    "labels": ("", "recorder labels, e.g. policy=s3_axis,object=hammer,tilt_deg=15"),
}


def _nodes(context):
    v = {k: LaunchConfiguration(k).perform(context) for k in ARGS}
    truthy = lambda s: s.lower() in ("1", "true", "yes")
    bag, rrd = launch_outputs(v["output"])   # FileExistsError: nothing started
    procs = hardware_graph(
        record=truthy(v["record"]), viewer=truthy(v["viewer"]),
        policy={"checkpoint": v["checkpoint"]} if v["checkpoint"] else {},
        recorder={"output": bag, "labels": v["labels"]},
        reskin={"port": v["reskin_port"]}, allegro={"can_channel": v["can_channel"]},
        viewer_params={"rrd_path": rrd})
    env = dds_env(truthy(v["loopback_dds"]))
    return [Node(package=p.package, executable=p.executable, name=p.name, output="screen",
                 parameters=[*p.params_paths(), p.overrides], additional_env=env) for p in procs]


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(k, default_value=d, description=h) for k, (d, h) in ARGS.items()]
                             + [OpaqueFunction(function=_nodes)])
