"""Sim against itself is clean (issue 17 item 1): bags recorded through the real graph
(`python -m iht_bringup.sim_graph --record`, as fast as possible and in real time, tactile and raw
mode, two objects and tilts), analysed by the mismatch tool with the scene they were recorded
with, give `nothing_missing` and name nothing; the replay reproduces sim_node's joint and object
streams to within 1e-6 rad and 1e-6 m, and the raw field to within its white noise.

Before the fix (the replay held the first command from the start while sim_node held the grasp
target, applied commands on arrival not at their stamp, read the body poses one step late and ran
on a model with an extra internal body) the same kind of bags read 31-55x noise on the joints and
13-14x on the object before any fit, and the verdict was `ambiguous` or `partly_explained`."""
import subprocess
import sys

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.mismatch.analyze import analyze
from tactile_iht.mismatch.bagio import from_bag
from tactile_iht.mismatch.model import Channel, State
from tactile_iht.mismatch.replay import EngineParams, Replayer
from tactile_iht.mismatch.report import to_json
from tactile_iht.policy import make_test_checkpoint
from tactile_iht.sim.scene import SceneConfig


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_test_checkpoint(tmp_path_factory.mktemp("ck") / "test_s3.pt", modality="s3_axis")


def record(out, ckpt, obj, tilt, mode, seed, fast, exact):
    timing = ["--fast", "--episode-s", "4"] if fast else ["--real-time-factor", "1", "--episode-s", "4"]
    r = subprocess.run([sys.executable, "-m", "iht_bringup.sim_graph", "--checkpoint", str(ckpt), "--record",
                        "--object", obj, "--tilt", str(tilt), "--mode", mode, "--seed", str(seed), *timing,
                        "--out", str(out), "--param", "policy_node.ramp_s:=0.5", "--param", "policy_node.settle_s:=0.0",
                        *(["--param", "sim_node.encoder_ticks:=false", "--param", "sim_node.mocap_noise:=false"] if exact else [])],
                       capture_output=True, text=True, timeout=150)
    assert (out / "bag").exists(), r.stdout + r.stderr
    return from_bag(out / "bag")


@pytest.mark.slow
@pytest.mark.parametrize("obj, tilt, exact, runs", [
    # (mode, seed, fast): train, held out (the tool needs the same streams in both). exact: sim_node's
    # encoder ticks and mocap noise switched off; else its default, the robot's resolution and noise
    ("cylinder", 0.0, True, [("tactile", 0, True), ("tactile", 1, False)]),
    ("hammer", 15.0, False, [("raw", 2, True), ("raw", 3, False)]),
])
def test_sim_graph_bags_analysed_with_their_scene_are_nothing_missing(obj, tilt, exact, runs, ckpt, tmp_path):
    recs = [record(tmp_path / f"{mode}_{seed}", ckpt, obj, tilt, mode, seed, fast, exact) for mode, seed, fast in runs]
    cfg = SceneConfig(object=obj, tilt_deg=tilt)
    for rec in recs:
        assert rec.meta.get("command_source") == "/sim/joint_target", rec.meta
        rep = Replayer(cfg, rec)
        assert rep.sim_start   # recognised as starting at sim_node's scripted grasp
        ch = Channel(rep)
        r = ch.residual(ch.predict(rep.run([EngineParams()])[0], State()))
        if exact:
            assert np.abs(r["q"]).max() < 1e-6, np.abs(r["q"]).max()
            assert np.abs(r["obj"]).max() < 1e-6, np.abs(r["obj"]).max()
        else:   # half an encoder tick; the mocap's 0.1 mm (5 sigma) and 2 mrad per axis
            assert np.abs(r["q"]).max() <= 0.5 * C.RAD_PER_TICK + 1e-9, np.abs(r["q"]).max()
            assert np.abs(r["obj"][:, :3]).max() < 5e-4 and np.std(r["obj"][:, 3:]) < 3e-3, r["obj"].std(0)
        if rec.has_tactile:   # only the field model's white noise (1e-7 T per axis) is left
            assert np.sqrt(np.mean(r["tac"] ** 2)) < 3e-7, np.sqrt(np.mean(r["tac"] ** 2))
    res = to_json(analyze(cfg, recs[:1], recs[1:], progress=lambda s: None))
    assert res["verdict"] == "nothing_missing", res
    assert not res["accepted"] and not res["ambiguous"] and res["top1"] is None
    before = res["residual_norm_rms"]["before"]
    for split in ("train", "held"):   # before any fit, in units of the noise floor
        if exact:
            assert before[split]["q"] < 1e-3 and before[split]["obj"] < 1e-3, before   # noiseless streams, exact
        else:   # the sensors' own noise: ~1
            assert before[split]["q"] < 1.5 and before[split]["obj"] < 1.5, before
        if "tac" in before[split]:
            assert before[split]["tac"] < 1.2, before   # the field's white noise alone: ~1
