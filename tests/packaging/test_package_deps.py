"""Every ROS package declares what its modules import: a third-party module through its rosdep key
(`rosdep install --from-paths ros2_ws/src -i` installs those), a module without a rosdep key as a
pip requirement (named in the package.xml's "pip:" comment and pinned in requirements.txt), other
workspace packages and message packages by name. The core, tactile_iht, imports no ROS client
library. Imports are read with ast from each package's Python files (tests and setup.py excluded)."""
import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "ros2_ws/src"
PACKAGES = sorted(p.parent.name for p in SRC.glob("*/package.xml"))

# import name -> rosdep key (rosdistro rosdep/python.yaml)
ROSDEP = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
          "matplotlib": "python3-matplotlib", "mujoco": "python3-mujoco-pip", "torch": "python3-torch",
          "can": "python3-can", "serial": "python3-serial", "rosbags": "python3-rosbags-pip",
          "sklearn": "python3-sklearn", "tqdm": "python3-tqdm", "psutil": "python3-psutil"}
# import name -> pip distribution (no rosdep key)
PIP = {"mcap": "mcap", "rerun": "rerun-sdk", "threadpoolctl": "threadpoolctl", "mujoco_warp": "mujoco-warp",
       "warp": "warp-lang"}
# ROS packages imported by module name
ROS = {"rclpy", "launch", "launch_ros", "ament_index_python", "sensor_msgs", "std_msgs", "geometry_msgs",
       "diagnostic_msgs", "std_srvs", "rosgraph_msgs", "lifecycle_msgs", "rcl_interfaces", "builtin_interfaces"}
ROS_CLIENT = {"rclpy", "launch", "launch_ros", "rcl_interfaces"}


def imports(pkg: str) -> set[str]:
    names = set()
    for path in (SRC / pkg).rglob("*.py"):
        if path.name == "setup.py" or "test" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {pkg}


def declared(pkg: str) -> tuple[set[str], set[str]]:
    text = (SRC / pkg / "package.xml").read_text()
    root = ET.fromstring(text)
    deps = {e.text.strip() for tag in ("exec_depend", "depend") for e in root.iter(tag)}
    pip = set()
    for m in re.finditer(r"<!--(.*?)-->", text, re.S):
        for line in m.group(1).splitlines():
            if line.strip().startswith("pip:"):
                pip |= {w.strip(" ,.") for w in line.split(":", 1)[1].split() if w.strip(" ,.")}
    return deps, pip


def pinned() -> set[str]:
    return {re.split(r"[\[=<>]", line.strip())[0].lower() for line in (ROOT / "requirements.txt").read_text().splitlines()
            if line.strip() and not line.startswith("#")}


def test_the_mapping_covers_every_import():
    unknown = {pkg: sorted(n for n in imports(pkg) if n not in ROSDEP and n not in PIP and n not in ROS
                           and n not in PACKAGES) for pkg in PACKAGES}
    assert not any(unknown.values()), f"imports the test does not know how to declare: {unknown}"


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_declares_what_it_imports(pkg):
    deps, pip = declared(pkg)
    used = imports(pkg)
    missing = sorted({ROSDEP[n] for n in used if n in ROSDEP} - deps)
    missing += sorted(n for n in used if (n in ROS or n in PACKAGES) and n not in deps)
    missing += sorted(f"pip: {PIP[n]}" for n in used if n in PIP and PIP[n] not in pip)
    assert not missing, f"{pkg}/package.xml lacks {missing}"
    assert {p.lower() for p in pip} <= pinned(), f"{pkg}: pip requirements not pinned in requirements.txt: {pip - pinned()}"


def test_the_core_imports_no_ros_client_library():
    assert not imports("tactile_iht") & ROS_CLIENT, imports("tactile_iht") & ROS_CLIENT


def test_every_package_xml_parses_as_ros_tools_read_it():
    catkin_pkg = pytest.importorskip("catkin_pkg.package")   # what colcon-ros and rosdep use
    for pkg in PACKAGES:
        parsed = catkin_pkg.parse_package(str(SRC / pkg))
        assert parsed.name == pkg
