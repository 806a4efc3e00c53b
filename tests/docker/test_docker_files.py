"""The Docker files (not buildable here: no engine) agree with the tested set-up: the same pins,
the same packages, existing launch files and executables, the ReSkin board's USB IDs."""
import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"


def test_dockerfile_uses_the_pinned_requirements_and_builds_the_workspace():
    text = (DOCKER / "Dockerfile").read_text()
    assert text.splitlines()[[i for i, l in enumerate(text.splitlines()) if l.startswith("FROM")][0]] == "FROM ros:jazzy-ros-base"
    assert "COPY requirements.txt" in text and "-r /tmp/requirements.docker.txt" in text
    assert "download.pytorch.org/whl/cpu" in text
    assert "colcon build" in text and "COPY ros2_ws/src /ws/src" in text
    req = (ROOT / "requirements.txt").read_text()
    # the image checks the same versions the venv pins
    assert "torch==2.13.0" in req and "startswith('2.13.0')" in text
    assert "mujoco==4.0.1" in req and "'4.0.1'" in text
    # the filter keeps every pin except the ROS wheels and colcon (apt provides those)
    pat = re.search(r"grep -vE '([^']+)'", text).group(1)
    kept = [l for l in req.splitlines() if l.strip() and not l.startswith("#") and not re.match(pat, l)]
    assert any(l.startswith("rerun-sdk==") for l in kept) and not any(l.startswith("ros-jazzy") for l in kept)


def test_compose_services_run_existing_entry_points():
    comp = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = comp["services"]
    assert set(services) == {"sim", "sim-launch", "hardware"}
    launch_dir = ROOT / "ros2_ws/src/iht_bringup/launch"
    for name, svc in services.items():
        assert svc["network_mode"] == "host", name
        cmd = svc["command"]
        if cmd[:2] == ["ros2", "launch"]:
            assert cmd[2] == "iht_bringup" and (launch_dir / cmd[3]).is_file(), cmd
        else:
            assert cmd[:3] == ["python3", "-m", "iht_bringup.sim_graph"], cmd
    assert "/dev/reskin:/dev/reskin" in services["hardware"]["devices"]


def test_no_compose_service_fixes_the_bag_folder():
    """A second run must not meet the first run's bag: the supervisor service takes its default,
    new run folder (no --out), the launch services an output folder in which each launch makes
    bag_<UTC time>."""
    services = yaml.safe_load((DOCKER / "compose.yaml").read_text())["services"]
    assert "--out" not in services["sim"]["command"], services["sim"]["command"]
    for name in ("sim-launch", "hardware"):
        outputs = [a for a in services[name]["command"] if a.startswith("output:=")]
        assert len(outputs) == 1 and not outputs[0].rstrip("/").endswith("/bag"), services[name]["command"]
    launch_dir = ROOT / "ros2_ws/src/iht_bringup/launch"
    for f in ("sim_graph.launch.py", "hardware_graph.launch.py"):
        text = (launch_dir / f).read_text()
        assert "launch_outputs(" in text and '"bag")' not in text, f


def test_udev_rule_names_the_reskin_board():
    rule = (DOCKER / "99-reskin.rules").read_text()
    line = [l for l in rule.splitlines() if l and not l.startswith("#")][0]
    assert 'ATTRS{idVendor}=="239a"' in line and 'ATTRS{idProduct}=="80cb"' in line and 'SYMLINK+="reskin"' in line
