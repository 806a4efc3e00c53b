"""The benchmark's graph recordings in small (issue 17 item 8): bags recorded through the real graph
(`python -m iht_bringup.sim_graph --fast --record`, the packaged trained policy acting), a clean
pair and a pair with a concealed Coulomb friction of 0.03 N*m on the flexion joints (an overlay
file written here by hand and given to sim_node, never the tool's candidate code), analysed by
`python -m tactile_iht.mismatch` with the full library. Clean: nothing named; Coulomb: top-1
`coulomb`, the fitted friction on the injected joints within 20 % of the injected value.
`benchmarks/mismatch_benchmark.py --cases 'graph/*'` runs the whole family."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tactile_iht import constants as C

FC = 0.03
FLEX = [1, 2, 5, 6, 9, 10, 13, 14]   # the flexion joints, which carry the grasp's gravity load
ENV = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")


def record(out, seed, overlay=None):
    r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--record", "--fast", "--episode-s", "4",
                        "--seed", str(seed), "--out", str(out), *(["--overlay", str(overlay)] if overlay else [])],
                       capture_output=True, text=True, timeout=200, env=ENV)
    assert r.returncode == 0 and (out / "bag").exists(), r.stdout + r.stderr
    return out / "bag"


def analyse(train, held, out):
    r = subprocess.run([sys.executable, "-m", "tactile_iht.mismatch", str(train), "--held-out", str(held), "--out", str(out)],
                       capture_output=True, text=True, timeout=400, env=ENV)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / "mismatch.json").read_text())


@pytest.mark.slow
def test_clean_graph_pair_names_nothing(tmp_path):
    js = analyse(record(tmp_path / "r0", 0), record(tmp_path / "r1", 1), tmp_path / "out")
    assert js["verdict"] == "nothing_missing", js["verdict"]
    assert js["top1"] is None and not js["accepted"] and not js["ambiguous"], (js["top1"], js["ambiguous"])


@pytest.mark.slow
def test_concealed_coulomb_in_sim_node_is_named_within_20_percent(tmp_path):
    truth = tmp_path / "truth.yaml"
    truth.write_text("mismatch_overlay: 1\nengine:\n  frictionloss:\n" +
                     "".join(f"    {C.JOINT_NAMES[i]}: {FC}\n" for i in FLEX))
    js = analyse(record(tmp_path / "r10", 10, truth), record(tmp_path / "r11", 11, truth), tmp_path / "out")
    assert js["top1"] == "coulomb", (js["top1"], js["verdict"])
    eff = next(e for acc in js["accepted"] for e in acc["effects"] if e["effect"] == "coulomb")
    fc = [eff["params"][f"Fc[{C.JOINT_NAMES[i]}]"]["value"] for i in FLEX]
    assert abs(np.mean(fc) - FC) <= 0.2 * FC, fc
    others = [v["value"] for k, v in eff["params"].items() if k not in {f"Fc[{C.JOINT_NAMES[i]}]" for i in FLEX}]
    assert all(v < 0.2 * FC for v in others), eff["params"]   # joints without friction get (almost) none
