"""sim_node's `overlay` parameter: a bad file stops the node with exit 2 naming it (the model
values are tested on the node's core, tests/tactile_iht/sim/test_world_overlay.py); the
sim_graph launcher's --overlay reaches sim_node as that parameter."""
import subprocess
from pathlib import Path

import yaml

from iht_bringup.graph import NodeProc
from iht_bringup.sim_graph import build_parser, main, make_graph


def sim_proc(**overrides) -> NodeProc:
    return NodeProc("sim_node", "sim_bridge", "sim_node", [("sim_bridge", "sim_node.yaml")], overrides)


def test_bad_overlay_parameter_exits_2_naming_the_file(tmp_path):
    bad = tmp_path / "overlay.yaml"
    bad.write_text(yaml.safe_dump({"mismatch_overlay": 1, "engine": {"frictionlos": {"joint_2.0": 0.05}}}))
    r = subprocess.run(sim_proc(overlay=str(bad)).command(), capture_output=True, text=True, timeout=60)
    out = r.stdout + r.stderr
    assert r.returncode == 2, out
    assert "unknown key(s) ['frictionlos'] in section 'engine'" in out and str(bad) in out, out
    assert "Traceback" not in out, out


def test_sim_graph_overlay_option_is_the_sim_node_parameter(tmp_path):
    ov = tmp_path / "ov.yaml"
    a = build_parser().parse_args(["--overlay", str(ov)])
    sim = make_graph(a, tmp_path)[0]
    assert sim.name == "sim_node" and sim.overrides["overlay"] == str(ov.resolve())
    assert "overlay" not in make_graph(build_parser().parse_args([]), tmp_path)[0].overrides


def test_sim_graph_rejects_a_missing_overlay_before_starting(tmp_path, capsys):
    missing = tmp_path / "missing.yaml"
    code = main(["--overlay", str(missing), "--checkpoint", str(tmp_path / "x.pt"), "--out", str(tmp_path / "o")])
    assert code == 2
    assert f"overlay file '{missing}' does not exist" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()   # nothing was started


def test_sim_node_starts_with_a_valid_overlay_and_says_so(tmp_path):
    import time
    from iht_bringup.sim_graph import Supervisor
    ov = tmp_path / "ov.yaml"
    ov.write_text(yaml.safe_dump({"mismatch_overlay": 1, "engine": {"frictionloss": {"joint_2.0": 0.05}},
                                  "sensor": {"joint_state_delay_s": 0.01}}))
    sup = Supervisor([sim_proc(overlay=str(ov))], tmp_path / "logs")
    log = tmp_path / "logs" / "sim_node.log"
    sup.start()
    try:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end and not (log.exists() and f"overlay {ov}" in log.read_text()):
            time.sleep(0.2)
            sup.check()
    finally:
        codes = sup.stop()
    assert f"overlay {ov}" in log.read_text(), log.read_text()
    assert codes == {"sim_node": 0}, (codes, log.read_text())
