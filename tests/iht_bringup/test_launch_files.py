"""The launch_ros files (not runnable here: no launch/launch_ros wheels) are valid Python and start
exactly the supervisor's process list with its parameter files; every parameter file exists."""
import ast
import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

from iht_bringup.graph import hardware_graph, sim_graph

LAUNCH_DIR = Path(__file__).resolve().parents[2] / "ros2_ws/src/iht_bringup/launch"


def _stub_launch(monkeypatch):
    """Minimal stand-ins for launch / launch_ros: enough to evaluate the files' node lists."""
    launch = types.ModuleType("launch")
    actions = types.ModuleType("launch.actions")
    subst = types.ModuleType("launch.substitutions")
    lros = types.ModuleType("launch_ros")
    lros_actions = types.ModuleType("launch_ros.actions")

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    launch.LaunchDescription = lambda entities: list(entities)
    actions.DeclareLaunchArgument = lambda name, default_value, description: ("arg", name, default_value)
    actions.OpaqueFunction = lambda function: ("opaque", function)
    subst.LaunchConfiguration = LaunchConfiguration
    lros_actions.Node = lambda **kw: kw
    for name, mod in {"launch": launch, "launch.actions": actions, "launch.substitutions": subst,
                      "launch_ros": lros, "launch_ros.actions": lros_actions}.items():
        monkeypatch.setitem(sys.modules, name, mod)


def _evaluate(path: Path, overrides: dict[str, str]):
    spec = importlib.util.spec_from_file_location(path.stem.replace(".", "_"), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    entities = mod.generate_launch_description()
    context = {name: default for kind, name, default in (e for e in entities if e[0] == "arg")}
    context.update(overrides)
    (fn,) = [e[1] for e in entities if e[0] == "opaque"]
    return fn(context)


@pytest.mark.parametrize("name", ["sim_graph.launch.py", "hardware_graph.launch.py"])
def test_launch_files_parse(name):
    ast.parse((LAUNCH_DIR / name).read_text())


def test_sim_launch_matches_the_supervisor(monkeypatch, tmp_path):
    _stub_launch(monkeypatch)
    nodes = _evaluate(LAUNCH_DIR / "sim_graph.launch.py",
                      {"mode": "raw", "record": "true", "object": "hammer", "tilt_deg": "15", "output": str(tmp_path)})
    procs = sim_graph("raw", record=True)
    assert [n["name"] for n in nodes] == [p.name for p in procs] == \
        ["sim_node", "binarizer_node", "policy_node", "recorder_node"]
    for n, p in zip(nodes, procs):
        assert (n["package"], n["executable"]) == (p.package, p.executable)
        assert n["parameters"][:-1] == p.params_paths()
    sim = nodes[0]["parameters"][-1]
    assert sim["object"] == "hammer" and sim["tilt_deg"] == 15.0 and sim["tactile_mode"] == "raw"
    bag = Path(nodes[3]["parameters"][-1]["output"])
    assert bag.parent == tmp_path and re.fullmatch(r"bag_\d{8}-\d{6}", bag.name), bag   # one bag per launch


@pytest.mark.parametrize("name", ["sim_graph.launch.py", "hardware_graph.launch.py"])
def test_a_launch_refuses_an_existing_bag_folder_before_any_node(name, monkeypatch, tmp_path):
    from iht_bringup import graph
    _stub_launch(monkeypatch)
    monkeypatch.setattr(graph, "utc_stamp", lambda: "20261219-120000")
    (tmp_path / "bag_20261219-120000").mkdir()
    with pytest.raises(FileExistsError, match=f"the bag folder {tmp_path / 'bag_20261219-120000'} already exists"):
        _evaluate(LAUNCH_DIR / name, {"record": "true", "output": str(tmp_path)})


def test_hardware_launch_matches_the_graph(monkeypatch):
    _stub_launch(monkeypatch)
    nodes = _evaluate(LAUNCH_DIR / "hardware_graph.launch.py", {"reskin_port": "/dev/ttyACM3"})
    procs = hardware_graph()
    assert [n["name"] for n in nodes] == [p.name for p in procs] == \
        ["reskin_node", "binarizer_node", "allegro_node", "policy_node"]
    assert nodes[0]["parameters"][-1] == {"port": "/dev/ttyACM3"}
    assert nodes[2]["parameters"][-1] == {"can_channel": "can0"}


@pytest.mark.parametrize("name", ["sim_graph.launch.py", "hardware_graph.launch.py"])
def test_launches_load_the_loopback_dds_profile_unless_switched_off(name, monkeypatch, tmp_path):
    for v in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(v, raising=False)
    _stub_launch(monkeypatch)
    on = _evaluate(LAUNCH_DIR / name, {"output": str(tmp_path)})
    off = _evaluate(LAUNCH_DIR / name, {"output": str(tmp_path), "loopback_dds": "false"})
    for n in on:
        assert Path(n["additional_env"]["FASTRTPS_DEFAULT_PROFILES_FILE"]).is_file()
        assert n["additional_env"]["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    for n in off:
        assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in n["additional_env"]


def test_every_parameter_file_is_installed():
    for p in sim_graph("raw", record=True, viewer=True) + hardware_graph(record=True, viewer=True):
        assert p.is_installed(), p.executable_path()
        for path in p.params_paths():
            assert Path(path).is_file(), f"{p.name}: {path}"


def test_each_simulated_graph_claims_a_domain_of_its_own(tmp_path):
    """graph.claim_domain: the environment's ROS_DOMAIN_ID when set; else the first domain of the
    range no other holder has locked, held until released (two sim_graph runs on one machine
    recorded each other's topics on the shared default domain)."""
    from iht_bringup.graph import claim_domain
    assert claim_domain({"ROS_DOMAIN_ID": "7"}, lock_dir=str(tmp_path)) == (7, None)
    d1, h1 = claim_domain({}, domains=range(60, 63), lock_dir=str(tmp_path))
    d2, h2 = claim_domain({}, domains=range(60, 63), lock_dir=str(tmp_path))
    d3, h3 = claim_domain({}, domains=range(60, 63), lock_dir=str(tmp_path))
    assert (d1, d2, d3) == (60, 61, 62)
    with pytest.raises(RuntimeError, match="every ROS_DOMAIN_ID in 60-62 is held"):
        claim_domain({}, domains=range(60, 63), lock_dir=str(tmp_path))
    h2.close()                                   # a run that ended frees its domain
    d4, h4 = claim_domain({}, domains=range(60, 63), lock_dir=str(tmp_path))
    assert d4 == 61
    # held by another process too (flock: per open file, whatever the process)
    import subprocess, sys
    code = ("from iht_bringup.graph import claim_domain; import sys; "
            f"print(claim_domain({{}}, domains=range(60, 64), lock_dir={str(tmp_path)!r})[0])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "63", out.stdout + out.stderr
