"""End to end: synthetic rosbag2 (MCAP) recordings -> manifest -> `python -m tactile_iht.analysis`."""
import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import SPREAD_PER_SCALE, bag_writer, make_rollout

from tactile_iht.analysis import InputError, load_rollout_npz, save_rollout
from tactile_iht.analysis.cli import main
from tactile_iht.analysis.loader import ManifestEntry, OutcomeConfig, load_manifest, load_rollout
from tactile_iht.constants import JOINT_NAMES


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Eight bags and a manifest; labels partly in the manifest, partly in the bags' custom_data."""
    write_bag = bag_writer()
    d = tmp_path_factory.mktemp("runs")
    entries = []
    for i in range(2):
        write_bag(d / f"p{i}", make_rollout(f"p{i}", "Proprio-Only", scale=0.1, z_sigma=0.1, seed=i))
        entries.append({"path": f"p{i}", "policy": "Proprio-Only", "object": "cylinder", "tilt": 0})
    write_bag(d / "s0", make_rollout("s0", "S3-Axis", scale=0.135, z_centre=1.0, seed=5))
    entries.append({"path": "s0", "policy": "S3-Axis", "object": "cylinder", "tilt": 0})
    # Every other message in a different joint order: read by name, the same numbers.
    write_bag(d / "s1", make_rollout("s1", "S3-Axis", scale=0.135, z_centre=1.0, seed=6), shuffle_names=True,
              custom={"policy": "S3-Axis", "object": "cylinder", "tilt_deg": 0})
    entries.append({"path": "s1"})
    # A failure with dispersed z_hat: the object slides backward.
    write_bag(d / "u0", make_rollout("u0", "U3-Axis", scale=0.135, z_centre=-1.0, z_sigma=1.0, seed=7),
              translation=-0.01)
    entries.append({"path": "u0", "policy": "U3-Axis", "object": "cylinder", "tilt": 0})
    # Bad inputs: no z_hat (and no object pose); too short for a gait cycle; a misnamed joint; a missing recording.
    write_bag(d / "noz", make_rollout("noz", "S3-Axis", scale=0.135), drop=("z", "pose"))
    entries.append({"path": "noz", "policy": "S3-Axis", "object": "cylinder", "tilt": 0})
    write_bag(d / "short", make_rollout("short", "S3-Axis", duration=0.9, z_centre=1.0))
    entries.append({"path": "short", "policy": "S3-Axis", "object": "cylinder", "tilt": 0})
    write_bag(d / "badname", make_rollout("badname", "S3-Axis"), names=list(JOINT_NAMES[:15]) + ["joint_15"])
    entries.append({"path": "badname", "policy": "S3-Axis", "object": "cylinder", "tilt": 0, "success": True})
    entries.append({"path": "gone", "policy": "S3-Axis"})
    manifest = d / "runs.yaml"
    manifest.write_text(yaml.safe_dump({"rollouts": entries}))
    return d, manifest




def test_loader_reads_by_name_and_finds_outcome(recordings):
    d, manifest = recordings
    entries = load_manifest(manifest)
    assert entries[0].path == d / "p0" and entries[0].tilt == 0.0
    r, problems = load_rollout(entries[3])         # s1: shuffled names, labels from custom_data
    ref = make_rollout("s1", "S3-Axis", scale=0.135, z_centre=1.0, seed=6)
    assert problems == [] and (r.policy, r.object, r.tilt) == ("S3-Axis", "cylinder", 0.0)
    np.testing.assert_array_equal(r.q, ref.q)
    np.testing.assert_array_equal(r.qdot, ref.qdot)
    np.testing.assert_allclose(r.t - r.t[0], ref.t, atol=1e-9)
    np.testing.assert_array_equal(r.z_hat, ref.z_hat)
    assert r.success is True and r.distance == pytest.approx(0.05)
    r, _ = load_rollout(entries[4])
    assert r.success is False and r.distance == pytest.approx(0.0)
    r, _ = load_rollout(entries[0], OutcomeConfig(threshold_m=0.06))   # moved 50 mm: below 60 mm
    assert r.success is False and r.distance == pytest.approx(0.05)
    r, problems = load_rollout(entries[7])
    assert r.q is None and r.success is True
    assert "missing names ['joint_15.0']" in problems[0] and "joint_15" in problems[0]


def test_cli_end_to_end(recordings, tmp_path, capsys):
    d, manifest = recordings
    out = tmp_path / "out"
    assert main(["--manifest", str(manifest), "--out", str(out), "--n-boot", "100", "--tsne-max-points", "300"]) == 0
    log = capsys.readouterr()
    assert "[4/9]" in log.out and "SKIPPED" in log.out
    for f in ("latent_tsne.png", "latent_dispersion.png", "phase_portraits.png", "report.md", "problems.md",
              "gait_section_std.md", "gait_section_joints.csv", "latent_correlation.csv", "latent_tsne.csv"):
        assert (out / f).stat().st_size > 0, f

    gait = {r["policy"]: r for r in read_csv(out / "gait_section_std.csv")}
    assert list(gait) == ["Proprio-Only", "S3-Axis", "U3-Axis"]
    assert float(gait["Proprio-Only"]["all"]) == pytest.approx(0.1 * SPREAD_PER_SCALE, rel=5e-3)
    assert float(gait["S3-Axis"]["index"]) == pytest.approx(0.135 * SPREAD_PER_SCALE, rel=5e-3)
    assert gait["S3-Axis"]["n_rollouts"] == "3"                     # s0, s1, noz (short and badname skipped)
    assert float(gait["S3-Axis"]["all_vs_ref_pct"]) == pytest.approx(35.0, abs=0.5)   # ref: Proprio-Only

    lat = {r["policy"]: r for r in read_csv(out / "latent_dispersion.csv")}
    assert float(lat["U3-Axis"]["dispersion"]) > 5 * float(lat["Proprio-Only"]["dispersion"])
    assert lat["S3-Axis"]["n_rollouts"] == "4"          # s0, s1, short, badname (noz has no z_hat)
    corr = read_csv(out / "latent_correlation.csv")[0]
    assert int(corr["n"]) == 7 and float(corr["value"]) < -0.9

    problems = (out / "problems.md").read_text()
    assert f"latent space: skipped: {d / 'noz'}: no estimated extrinsics z_hat on /policy/extrinsics" in problems
    assert f"gait: skipped: {d / 'short'}: too short for one gait cycle" in problems
    assert (f"gait: skipped: {d / 'badname'} /allegro/joint_states: missing names ['joint_15.0'] "
            "(expected joint_0.0..joint_15.0); reader: /allegro/joint_states: names ['joint_15'] ignored\n") in problems
    assert f"load: {d / 'noz'}: no /object/pose and no 'success' in the manifest: outcome unknown" in problems
    assert problems.count("load:") == 2                  # each other reason once, where it bites
    assert f"load: skipped: {d / 'gone'}: cannot read the recording" in problems
    summary = json.loads((out / "summary.json").read_text())
    assert summary["gait"]["portraits"] == [str(d / "p0"), str(d / "s0")]

    # The same command as a module gives the same numbers (fixed seeds).
    out2 = tmp_path / "out2"
    env = dict(os.environ, MPLBACKEND="Agg")
    res = subprocess.run([sys.executable, "-m", "tactile_iht.analysis", "--manifest", str(manifest),
                          "--out", str(out2), "--n-boot", "100", "--no-figures"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "problem: gait: skipped:" in res.stderr
    for f in ("latent_dispersion.csv", "gait_section_std.csv", "latent_correlation.csv", "gait_section_joints.csv"):
        assert (out2 / f).read_text() == (out / f).read_text(), f
    assert not list(out2.glob("*.png"))


def test_bad_manifests(tmp_path, capsys):
    assert main(["--manifest", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert f"manifest {tmp_path / 'none.yaml'} does not exist" in capsys.readouterr().err
    m = tmp_path / "m.yaml"
    m.write_text(yaml.safe_dump([{"path": "a", "polcy": "x"}]))
    assert main(["--manifest", str(m), "--out", str(tmp_path / "o")]) == 2
    assert "entry 1: unknown keys ['polcy']" in capsys.readouterr().err
    c = tmp_path / "m.csv"
    c.write_text("path,policy,object,tilt,success\nbag_a,S3-Axis,hammer,20,no\n")
    (e,) = load_manifest(c)
    assert e == ManifestEntry(tmp_path / "bag_a", "S3-Axis", "hammer", 20.0, False)
    # Nothing usable at all: exit 2 with the reason per recording.
    m.write_text(yaml.safe_dump(["missing_bag"]))
    assert main(["--manifest", str(m), "--out", str(tmp_path / "o")]) == 2
    assert "missing_bag" in capsys.readouterr().out


def test_simulated_rollouts_as_npz(tmp_path):
    r = make_rollout("sim", "S3-Axis", scale=0.5, seed=3, obj="hammer", tilt=15.0)
    r.distance = 0.031
    save_rollout(r, tmp_path / "sim_0.npz")
    back = load_rollout_npz(tmp_path / "sim_0.npz")
    for k in ("t", "q", "qdot", "z_hat", "t_z"):
        np.testing.assert_array_equal(getattr(back, k), getattr(r, k))
    assert (back.policy, back.object, back.tilt, back.success, back.distance) == ("S3-Axis", "hammer", 15.0, True, 0.031)
    # Through a manifest, whose labels win.
    (tmp_path / "m.csv").write_text("path,policy,object,tilt,success\nsim_0.npz,S3-sim,,,false\n")
    (e,) = load_manifest(tmp_path / "m.csv")
    got, problems = load_rollout(e)
    assert (got.policy, got.object, got.success, problems) == ("S3-sim", "hammer", False, [])
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="junk.npz: not a rollout .npz"):
        load_rollout(ManifestEntry(tmp_path / "junk.npz"))


def test_recording_is_trimmed_to_the_policy_run(tmp_path, write_bag):
    # The policy publishes z_hat only after its start-up ramp: here from t = 2 s on.
    r = make_rollout("late", "S3-Axis", scale=1.0)
    late = r.t_z >= 2.0
    r.t_z, r.z_hat = r.t_z[late], r.z_hat[late]
    write_bag(tmp_path / "late", r)
    entry = ManifestEntry(tmp_path / "late", policy="S3-Axis")
    got, problems = load_rollout(entry)
    assert problems == []
    assert got.t[0] - got.t_z[0] >= 0.0 and got.t[0] - got.t_z[0] < 1 / 300 + 1e-9
    assert len(got.t) == 3000 - 600
    # Object y = 0.05 m * t / 9.9 s (poses every 0.1 s up to 9.9 s): from 2 s on it moves 0.05 * 7.9 / 9.9.
    assert got.distance == pytest.approx(0.05 * 7.9 / 9.9, rel=1e-9)
    whole, _ = load_rollout(entry, trim=False)
    assert len(whole.t) == 3000 and whole.distance == pytest.approx(0.05)
