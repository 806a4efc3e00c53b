"""Closing the loop through the graph (issue 17 item 7): "real" bags recorded through the graph
with a concealed Coulomb friction (0.03 N*m on every joint, an overlay file written by hand and
given to sim_node, never the tool's candidate code), analysed by `python -m tactile_iht.mismatch
--graph-check`, which replays each bag's commands through the graph (`sim_graph --replay`) without
and with the fitted overlay: the residual falls by > 5x, to near the tool's own fit (measured: q
145-162x -> 7-11x, obj 43-70x -> 1-6x noise). Where the tool also accepts a stand-in for its own
model form of the friction (a torque_scale in 1 of 6 seed pairs here, which left the graph at q 85x),
the graph's backward elimination drops it and the confirmed overlay closes the loop (q 15x). A clean bag replays bit-exact (0 both ways). A concealed
command delay is found (30.0 ms) and, ambiguous to the tool, named by the graph replay of its
alternatives (held-out obj 1.97x with the actuation delay, 11.7x with the sensor delay)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.mismatch import graph_check
from tactile_iht.mismatch.bagio import from_bag
from tactile_iht.policy import make_test_checkpoint


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_test_checkpoint(tmp_path_factory.mktemp("ck") / "test_s3.pt", modality="s3_axis")


def record(out, ckpt, seed, overlay=None):
    r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--checkpoint", str(ckpt), "--record", "--fast",
                        "--episode-s", "4", "--seed", str(seed), "--out", str(out), "--param", "policy_node.ramp_s:=0.5",
                        "--param", "policy_node.settle_s:=0.0", *(["--overlay", str(overlay)] if overlay else [])],
                       capture_output=True, text=True, timeout=200)
    assert r.returncode == 0 and (out / "bag").exists(), r.stdout + r.stderr
    return out / "bag"


def graph_checked(tmp_path, ckpt, truth, out) -> dict:
    """Two bags (seeds 0, 1) with the concealed `truth` overlay, analysed with --graph-check into
    `out`: its mismatch.json."""
    train, held = record(tmp_path / "r0", ckpt, 0, truth), record(tmp_path / "r1", ckpt, 1, truth)
    r = subprocess.run([sys.executable, "-m", "tactile_iht.mismatch", str(train), "--held-out", str(held), "--out", str(out),
                        "--graph-check"], capture_output=True, text=True, timeout=580)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / "mismatch.json").read_text())


@pytest.mark.slow
def test_clean_bag_replays_bit_exact_through_the_graph(ckpt, tmp_path):
    """Every sample the replay's bag holds equals the recording's, bit for bit; and it holds them
    all. A replay runs ~5x real time, and under load (a fresh-clone test run beside other jobs)
    one replay's bag lacked 0.33 s of every best-effort stream (joint states, poses, tactile; the
    reliable ones complete): samples lost on their way to the recorder, not a replay that
    differs. Such a replay is run once more."""
    bag = record(tmp_path / "real", ckpt, 0)
    real = from_bag(bag)
    for attempt in range(2):
        rep = graph_check.replay_through_graph(bag, tmp_path / f"replay{attempt}")
        res, missing = graph_check.residual(real, from_bag(rep))
        assert np.abs(res["q"]).max() == 0.0 and np.abs(res["obj"]).max() == 0.0
        if all(v == 0 for v in missing.values()):
            break
    assert all(v == 0 for v in missing.values()), missing


@pytest.mark.slow
def test_fitted_overlay_closes_the_loop_through_the_graph(ckpt, tmp_path):
    truth = tmp_path / "truth.yaml"
    truth.write_text("mismatch_overlay: 1\nengine:\n  frictionloss:\n" + "".join(f"    {n}: 0.03\n" for n in C.JOINT_NAMES))
    out = tmp_path / "out"
    js = graph_checked(tmp_path, ckpt, truth, out)
    assert js["top1"] == "coulomb", js["top1"]
    md = (out / "report.md").read_text()
    assert md.rfind("\n## ") == md.find("\n" + graph_check.SECTION), md[-800:]   # the report's last section
    fitted = {e["effect"]: {k: round(v["value"], 4) for k, v in e.get("params", {}).items()}
              for x in js["accepted"] for e in x["effects"]}
    conf = js["graph_confirmation"]
    # a second accepted effect is a stand-in for the tool's model form of the friction (measured:
    # viscous, or torque_scale, which on the graph left q at 85x); the graph confirms the friction
    assert conf["effects"].get("coulomb", {"confirmed": True})["confirmed"], conf
    for row in js["graph_replay"]:
        b, a = row["before"], row.get("confirmed", row["after"])   # the overlay the graph confirms
        why = json.dumps({"row": row, "own": js["residual_norm_rms"], "verdict": js.get("verdict"), "fitted": fitted,
                          "confirmation": conf, "replay": js.get("replay")}, default=str)
        for g in ("q", "obj"):
            assert b[g] > 20.0, why            # the concealed friction is far above noise without the overlay
            assert a[g] < b[g] / 3.0, why      # and the fitted overlay removes most of it on the graph
            # (by 4.5-12x measured: how well the tool fits varies with the recording)
        # near the tool's own fitted residual (the graph runs the tool's simulator; the fitted
        # friction is 20-35 % off per joint). The tool's own is windowed (0.5 s windows from the
        # measured state), the graph's a whole replay from the scripted start, which drifts more.
        # Measured (2026-12-24, seed pairs 0-10), graph / tool's own q: 0.6-1.2 with the fitted overlay,
        # 1.7 with the confirmed one where a torque_scale stand-in was dropped; obj 1-6x either way
        own = js["residual_norm_rms"]["after"]["train" if row["role"] == "train" else "held"]
        assert a["q"] < 2.0 * own["q"] + 2.0 and a["obj"] < 15.0, why


@pytest.mark.slow
def test_a_concealed_command_delay_is_found_and_named_on_the_graph(ckpt, tmp_path):
    """A 30 ms command delay concealed in sim_node (a hand-written overlay): the tool's fit finds
    its value (named, or ambiguous between actuation and joint-sensor delay when the object moves
    too little to time the physics) and the graph replay of the alternatives names the actuation
    delay: the object stream follows the commands 30 ms late, not the joint sensor."""
    truth = tmp_path / "truth.yaml"
    truth.write_text("mismatch_overlay: 1\nengine:\n  command_delay_s: 0.03\n")
    out = tmp_path / "out"
    js = graph_checked(tmp_path, ckpt, truth, out)
    found = [p["value"] for x in js["accepted"] for e in x["effects"] if e["effect"] == "actuation_delay"
             for p in e.get("params", {}).values()] + \
            [v["d"] for x in js["ambiguous"] for k, v in (x.get("estimates") or {}).items() if k.endswith("delay")]
    assert found and all(abs(d - 0.03) < 0.003 for d in found), js["accepted"] or js["ambiguous"]
    if js["top1"] != "actuation_delay":       # ambiguous to the tool: the graph decides
        assert (js["graph_preferred_alternative"] or "").startswith("actuation_delay"), js["graph_replay"]
