"""ros2 launch iht_bringup sim_graph.launch.py [object:=cylinder] [tilt_deg:=0.0] [mode:=tactile|raw]
[checkpoint:=PATH] [record:=false] [viewer:=false] [output:=runs/sim_graph] [real_time_factor:=1.0] [loopback_dds:=true]

The simulated graph for a real ROS 2 install: the same process list and parameter files as the
supervisor (`sim_graph`, iht_bringup/graph.py). Each launch records to its own bag,
<output>/bag_<UTC time> (and <output>/viewer_<UTC time>.rrd); an existing bag folder is refused
before any node starts. Without launch_ros (the pip-wheel set-up) use
`python -m iht_bringup.sim_graph`, which also supervises, times the episode and evaluates it.
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from iht_bringup.graph import dds_env, launch_outputs, sim_graph

ARGS = {
    "object": ("cylinder", "sim object: cylinder, cylinder_train, hammer, screwdriver, bottle"),
    "tilt_deg": ("0.0", "hand tilt, degrees (+ = translation direction uphill)"),
    "mode": ("tactile", "tactile: sim publishes signs; raw: sim publishes field and binarizer_node runs"),
    "seed": ("0", "sim noise seed"),
    "checkpoint": ("", "policy checkpoint; empty = the packaged s3_axis.pt"),
    "real_time_factor": ("1.0", "sim seconds per wall second (0 = as fast as possible)"),
    "record": ("false", "run recorder_node (bag in <output>/bag_<UTC time>)"),
    "viewer": ("false", "run viewer_node (rerun, <output>/viewer_<UTC time>.rrd)"),
    "loopback_dds": ("true", "Fast DDS on 127.0.0.1 only (iht_bringup/config/fastdds_loopback.xml); "
                             "false for a graph spread over several machines"),
    "output": ("runs/sim_graph", "output folder for the bags and .rrd files, one of each per launch"),
}


def _nodes(context):
    v = {k: LaunchConfiguration(k).perform(context) for k in ARGS}
    truthy = lambda s: s.lower() in ("1", "true", "yes")
    bag, rrd = launch_outputs(v["output"])   # FileExistsError: nothing started
    procs = sim_graph(
        v["mode"], record=truthy(v["record"]), viewer=truthy(v["viewer"]),
        sim={"object": v["object"], "tilt_deg": float(v["tilt_deg"]), "seed": int(v["seed"]),
             "real_time_factor": float(v["real_time_factor"])},
        policy={"checkpoint": v["checkpoint"]} if v["checkpoint"] else {},
        recorder={"output": bag,
                  "labels": f"object={v['object']},tilt_deg={v['tilt_deg']},seed={v['seed']},mode={v['mode']}"},
        viewer_params={"rrd_path": rrd, "scene_object": v["object"]})
    env = dds_env(truthy(v["loopback_dds"]))
    return [Node(package=p.package, executable=p.executable, name=p.name, output="screen",
                 parameters=[*p.params_paths(), p.overrides], additional_env=env) for p in procs]


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(k, default_value=d, description=h) for k, (d, h) in ARGS.items()]
                             + [OpaqueFunction(function=_nodes)])
