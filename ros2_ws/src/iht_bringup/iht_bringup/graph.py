"""The node graphs as data: which executables run, with which parameter files and overrides.

One list per graph, used by the supervisor (``sim_graph``) and by the launch files, so the two
cannot drift apart. No rclpy and no launch imports here.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field

RUN_STAMP = "%Y%m%d-%H%M%S"                   # UTC time in run and bag folder names
SIM_GRAPH_PARAMS = "sim_graph.yaml"          # iht_bringup/config: sim-specific overrides (use_sim_time)
HARDWARE_GRAPH_PARAMS = "hardware_graph.yaml"
LOOPBACK_DDS_PROFILE = "fastdds_loopback.xml"  # iht_bringup/config: Fast DDS transports on 127.0.0.1 only
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")   # Fast DDS 2.x, 3.x


@dataclass
class NodeProc:
    """One node process: ros2 run <package> <executable> with parameter files and overrides."""

    name: str                                  # node name (also the key of its YAML section)
    package: str
    executable: str
    params_files: list[tuple[str, str]] = field(default_factory=list)  # (package, config file name)
    overrides: dict[str, object] = field(default_factory=dict)

    def executable_path(self) -> str:
        """lib/<pkg>/<exe> under the package prefix (what ros2 run looks up)."""
        from ament_index_python.packages import get_package_prefix
        return os.path.join(get_package_prefix(self.package), "lib", self.package, self.executable)

    def params_paths(self) -> list[str]:
        from ament_index_python.packages import get_package_share_directory
        return [os.path.join(get_package_share_directory(p), "config", f) for p, f in self.params_files]

    def is_installed(self) -> bool:
        try:
            return os.access(self.executable_path(), os.X_OK)
        except Exception:  # noqa: BLE001 (PackageNotFoundError and friends)
            return False

    def command(self) -> list[str]:
        """argv for a separate process, parameters as ROS arguments (files first, overrides win)."""
        argv = [self.executable_path(), "--ros-args"]
        for path in self.params_paths():
            argv += ["--params-file", path]
        for k, v in self.overrides.items():
            argv += ["-p", f"{k}:={ros_value(v)}"]
        return argv


def ros_value(v: object) -> str:
    """A Python value as a ROS command-line parameter value (YAML)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        # strings inside a list are quoted: "can:stall@5:0.2" is not a plain YAML scalar there
        return "[" + ",".join(json.dumps(x) if isinstance(x, str) else ros_value(x) for x in v) + "]"
    if isinstance(v, str) and v == "":
        return "''"
    return str(v)


def _own(name: str, pkg: str, graph_params: str) -> list[tuple[str, str]]:
    return [(pkg, f"{name}.yaml"), ("iht_bringup", graph_params)]


def sim_graph(tactile_mode: str = "tactile", record: bool = False, viewer: bool = False,
              sim: dict | None = None, policy: dict | None = None, recorder: dict | None = None,
              viewer_params: dict | None = None, binarizer: dict | None = None) -> list[NodeProc]:
    """The simulated graph in start order: sim_node, binarizer_node (raw mode), policy_node,
    recorder_node and viewer_node (when asked for)."""
    if tactile_mode not in ("tactile", "raw"):
        raise ValueError(f"tactile_mode must be 'tactile' or 'raw', got {tactile_mode!r}")
    procs = [NodeProc("sim_node", "sim_bridge", "sim_node", _own("sim_node", "sim_bridge", SIM_GRAPH_PARAMS),
                      {"tactile_mode": tactile_mode, **(sim or {})})]
    if tactile_mode == "raw":
        procs.append(NodeProc("binarizer_node", "reskin_driver", "binarizer_node",
                              _own("binarizer_node", "reskin_driver", SIM_GRAPH_PARAMS), dict(binarizer or {})))
    procs.append(NodeProc("policy_node", "translation_policy", "policy_node",
                          _own("policy_node", "translation_policy", SIM_GRAPH_PARAMS), dict(policy or {})))
    if record:
        procs.append(NodeProc("recorder_node", "iht_bringup", "recorder_node",
                              _own("recorder_node", "iht_bringup", SIM_GRAPH_PARAMS), dict(recorder or {})))
    if viewer:
        procs.append(NodeProc("viewer_node", "iht_bringup", "viewer_node",
                              _own("viewer_node", "iht_bringup", SIM_GRAPH_PARAMS), dict(viewer_params or {})))
    return procs


def hardware_graph(record: bool = False, viewer: bool = False, policy: dict | None = None,
                   recorder: dict | None = None, reskin: dict | None = None, allegro: dict | None = None,
                   viewer_params: dict | None = None) -> list[NodeProc]:
    """The robot graph: reskin_node, binarizer_node, allegro_node, policy_node (+ recorder, viewer)."""
    procs = [NodeProc("reskin_node", "reskin_driver", "reskin_node", _own("reskin_node", "reskin_driver", HARDWARE_GRAPH_PARAMS),
                      dict(reskin or {})),
             NodeProc("binarizer_node", "reskin_driver", "binarizer_node",
                      _own("binarizer_node", "reskin_driver", HARDWARE_GRAPH_PARAMS)),
             NodeProc("allegro_node", "allegro_driver", "allegro_node", _own("allegro_node", "allegro_driver", HARDWARE_GRAPH_PARAMS),
                      dict(allegro or {})),
             NodeProc("policy_node", "translation_policy", "policy_node",
                      _own("policy_node", "translation_policy", HARDWARE_GRAPH_PARAMS), dict(policy or {}))]
    if record:
        procs.append(NodeProc("recorder_node", "iht_bringup", "recorder_node",
                              _own("recorder_node", "iht_bringup", HARDWARE_GRAPH_PARAMS), dict(recorder or {})))
    if viewer:
        procs.append(NodeProc("viewer_node", "iht_bringup", "viewer_node", _own("viewer_node", "iht_bringup", HARDWARE_GRAPH_PARAMS),
                              dict(viewer_params or {})))
    return procs


def dds_env(loopback: bool = True, environ: dict | None = None) -> dict[str, str]:
    """Environment variables for a graph's node processes: discovery on this host
    (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless the environment sets a range) and, with
    `loopback`, the loopback-only Fast DDS profile (UDPv4 on 127.0.0.1 and shared memory, so
    no DDS socket listens on another interface). A profile the user has set already is kept.
    loopback=False is for a graph spread over several machines."""
    environ = os.environ if environ is None else environ
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") or "LOCALHOST"}
    if loopback and not any(environ.get(v) for v in PROFILE_VARS):
        from ament_index_python.packages import get_package_share_directory
        path = os.path.join(get_package_share_directory("iht_bringup"), "config", LOOPBACK_DDS_PROFILE)
        env.update({v: path for v in PROFILE_VARS})
    return env


SIM_DOMAINS = range(60, 102)   # ROS_DOMAIN_IDs for simulated graphs: not the default 0; <= 101 keeps
                               # every domain's DDS ports below Linux's ephemeral range


def claim_domain(environ: dict | None = None, domains=SIM_DOMAINS, lock_dir: str | None = None) -> tuple[int, object]:
    """A ROS_DOMAIN_ID of its own for a simulated graph, so that it neither hears nor commands
    another graph on this machine (a robot's graph on the default domain, or another simulation:
    two sim_graph runs on one machine recorded each other's /policy/action and /allegro/joint_cmd,
    and one replay's sim_node followed the other's policy). The environment's ROS_DOMAIN_ID if set
    (the user's choice; not locked); else the first of `domains` that no other process holds, held
    by an flock on <tmp>/iht_sim_graph.domain<N>.lock until the returned handle is closed or the
    process ends. (domain, handle or None). RuntimeError if every domain is taken."""
    import fcntl
    import tempfile
    environ = os.environ if environ is None else environ
    if environ.get("ROS_DOMAIN_ID", "").strip():
        return int(environ["ROS_DOMAIN_ID"]), None
    lock_dir = lock_dir or tempfile.gettempdir()
    for d in domains:
        f = open(os.path.join(lock_dir, f"iht_sim_graph.domain{d}.lock"), "a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        return d, f
    raise RuntimeError(f"every ROS_DOMAIN_ID in {domains.start}-{domains.stop - 1} is held by another simulated graph "
                       f"on this machine; set ROS_DOMAIN_ID to choose one")


def utc_stamp() -> str:
    return time.strftime(RUN_STAMP, time.gmtime())


def launch_outputs(output: str, stamp: str | None = None) -> tuple[str, str]:
    """(bag folder, .rrd file) of one launch: <output>/bag_<UTC time> and <output>/viewer_<UTC time>.rrd,
    so that every launch records to its own bag (the recorder refuses an existing folder). Raises
    FileExistsError naming the bag folder if it exists already, before anything starts."""
    stamp = stamp or utc_stamp()
    out = os.path.abspath(output)
    bag = os.path.join(out, f"bag_{stamp}")
    if os.path.exists(bag):
        raise FileExistsError(f"output:={output}: the bag folder {bag} already exists (a bag is never overwritten); "
                              "launch again in a second or give another output")
    return bag, os.path.join(out, f"viewer_{stamp}.rrd")
