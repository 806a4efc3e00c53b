"""Bad input: clear messages, never a confident wrong answer."""
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.mismatch.__main__ import main
from tactile_iht.mismatch.recording import Recording, RecordingError, excitation_report, validate


def _rec(dur=6.0, moving=True):
    t_js = np.arange(0, dur, 1 / 300)
    t_cmd = np.arange(0, dur, 1 / 20)
    amp = 0.2 if moving else 0.0
    q_cmd = np.tile(C.HOME_POSE, (len(t_cmd), 1)) + amp * np.sin(2 * np.pi * 0.5 * t_cmd)[:, None]
    q = np.tile(C.HOME_POSE, (len(t_js), 1)) + amp * np.sin(2 * np.pi * 0.5 * t_js)[:, None]
    return Recording("r", t_cmd, q_cmd, t_js, q, np.zeros_like(q), np.zeros_like(q))


def test_valid_recording_passes():
    assert validate(_rec()) == []


def test_too_short():
    with pytest.raises(RecordingError, match="too short.*need >= 4"):
        validate(_rec(2.0))


def test_clock_jump_backwards_and_gap():
    r = _rec()
    r.t_js = r.t_js.copy(); r.t_js[900:] -= 1.0
    with pytest.raises(RecordingError, match="clock jump in /allegro/joint_states"):
        validate(r)
    r = _rec()
    r.t_js = r.t_js.copy(); r.t_js[900:] += 2.0
    with pytest.raises(RecordingError, match="clock jump or dropout in /allegro/joint_states"):
        validate(r)


def test_a_pause_in_the_commands_is_a_held_target_not_a_refusal():
    # issue 17: "3.300 s without samples on /allegro/joint_cmd ... split the recording there" was a
    # refusal; the driver holds the last target through a pause, as the replay's zero-order hold does
    r = _rec(10.0)
    keep = (r.t_cmd < 3.0) | (r.t_cmd > 6.3)
    r.t_cmd, r.q_cmd = r.t_cmd[keep], r.q_cmd[keep]
    [w] = validate(r)
    assert "pauses 1 time(s) (longest 3.350 s, first after t = 2.950 s)" in w and "held" in w


def _bag_like(tmp_path):
    """A robot-like bag (commands on /allegro/joint_cmd only): joint states from t = 0, the first
    command at 0.6 s, the last at 5.95 s, joint states on to 9.25 s (the policy stopped), and the
    first three joint states sharing one stamp with different content (a re-stamped start)."""
    from tactile_iht.mismatch.bagio import to_bag
    r = _rec(9.25)
    keep = (r.t_cmd >= 0.6 - 1e-9) & (r.t_cmd < 6.0 - 1e-9)
    r.t_cmd, r.q_cmd = r.t_cmd[keep], r.q_cmd[keep]
    r.t_js = r.t_js.copy(); r.t_js[1:3] = r.t_js[0]
    r.q = r.q.copy(); r.q[1:3] += 1e-3
    d = tmp_path / "run_a" / "bag"
    to_bag(r, d)
    return d, r


def test_a_graph_bag_is_trimmed_to_its_commands_with_a_line_and_named_by_its_path(tmp_path):
    from tactile_iht.mismatch.bagio import from_bag
    d, r = _bag_like(tmp_path)
    rec = from_bag(d)
    assert rec.name == str(d)                                       # not "bag"
    assert np.all(np.diff(rec.t_js) > 0)                            # the repeated stamp: last kept
    assert rec.t_js[0] == pytest.approx(0.6, abs=1e-6)              # lead before the first command cut
    assert rec.t_js[-1] == pytest.approx(5.95 + 0.05, abs=2e-3)     # tail after the last command cut
    w = validate(rec)
    assert any("2 sample(s) with a repeated timestamp" in x and x.startswith(str(d)) for x in w), w
    assert any("trimmed the first 0.600 s" in x for x in w) and any("trimmed the last 3.2" in x for x in w), w


def test_cli_a_config_for_another_object_is_one_line_exit_2_nothing_written(tmp_path, capsys):
    r = _rec()
    r.meta = {"object": "hammer"}
    p = r.save(tmp_path / "rec.npz")
    cfg = tmp_path / "sim.yaml"
    cfg.write_text("object: cylinder\n")
    out = tmp_path / "o"
    assert main([str(p), str(p), "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "recorded with object 'hammer'" in err and "'cylinder'" in err
    assert not out.exists()


def test_mismatched_joint_names():
    r = _rec()
    r.joint_names = tuple(n.replace("joint_3.0", "finger_3") for n in C.JOINT_NAMES)
    with pytest.raises(RecordingError, match=r"missing \['joint_3.0'\], unexpected \['finger_3'\]"):
        validate(r)


def test_unexciting_recording_names_unidentifiable_effects():
    rep = excitation_report(_rec(moving=False))
    assert "coulomb" in rep and "multisine" in rep["coulomb"]
    assert "object_mass" in rep and "/object/pose" in rep["object_mass"]
    assert "taxel_crosstalk" in rep
    assert "actuation_vs_sensor_delay" in rep


def test_cli_missing_topics_and_no_held_out(tmp_path, capsys):
    r = _rec()
    np.savez(tmp_path / "nocmd.npz", t_js=r.t_js, q=r.q)
    assert main([str(tmp_path / "nocmd.npz"), "--held-out", str(tmp_path / "nocmd.npz"), "--out", str(tmp_path / "o")]) == 2
    assert "missing streams ['t_cmd', 'q_cmd']" in capsys.readouterr().err
    p = r.save(tmp_path / "ok.npz")
    assert main([str(p), "--out", str(tmp_path / "o")]) == 2
    assert "need a held-out recording" in capsys.readouterr().err
    assert main([str(tmp_path / "absent.npz"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main([str(p), str(p), "--workers", "0", "--out", str(tmp_path / "o")]) == 2
    assert "workers must be an integer >= 1" in capsys.readouterr().err


def test_analysis_never_reads_the_generator():
    """The proof's independence: no analysis module imports the truth generator or its labels."""
    import pathlib
    import tactile_iht.mismatch as mm
    root = pathlib.Path(mm.__path__[0])
    for f in root.glob("*.py"):
        if f.name != "synthetic.py":
            assert "synthetic" not in f.read_text(), f"{f.name} refers to the truth generator"


def _with_object(speed: float, noise: float = 1e-4, seed: int = 0) -> Recording:
    """The bare recording plus a 240 Hz object pose moving at `speed` m/s along x, with mocap noise."""
    r = _rec()
    tp = np.arange(0, r.duration, 1 / C.MOCAP_HZ)
    rng = np.random.default_rng(seed)
    pos = np.array([0.0, 0.0, 0.05]) + np.outer(tp, [speed, 0.0, 0.0]) + rng.normal(0, noise, (len(tp), 3))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (len(tp), 1))
    r.t_pose, r.obj_pos, r.obj_quat = tp, pos, quat
    return r


def test_start_speed_is_the_line_through_the_first_quarter_second():
    from tactile_iht.mismatch.recording import start_speed
    v, se = start_speed(_with_object(0.003, noise=0.0))
    assert v == pytest.approx(0.003, rel=1e-9) and se == pytest.approx(0.0, abs=1e-12)
    # 61 samples over 0.25 s with 0.1 mm noise: se = sigma / sqrt(sum (t - tbar)^2) = 1e-4 / sqrt(61 * 0.25^2 / 12)
    v, se = start_speed(_with_object(0.0))
    assert se == pytest.approx(1e-4 / np.sqrt(61 * 0.25 ** 2 / 12 * (1 + 2 / 60)), rel=0.2)
    assert v < 4 * se


def test_an_object_moving_at_the_start_is_warned_about_a_resting_one_is_not():
    w = validate(_with_object(0.003))
    assert len(w) == 1 and w[0].startswith("r: the object is moving at 3.0 mm/s") and "settled grasp" in w[0]
    assert "start the recorder while the hand holds the object still" in w[0]   # what to record instead
    assert validate(_with_object(0.0)) == []
    assert validate(_with_object(0.0002)) == []      # 0.2 mm/s: below the 0.5 mm/s threshold


def test_initial_position_uncertainty_is_the_median_noise_and_the_lag_of_a_creeping_object():
    from tactile_iht.mismatch.recording import initial_position_uncertainty
    # at rest, 0.1 mm noise: the 50 ms median (13 poses at 240 Hz, t = 0 .. 50 ms) is off by
    # 1.2533 sigma / sqrt(13) per axis
    u = initial_position_uncertainty(_with_object(0.0), 0.05)
    assert float(np.mean(u)) == pytest.approx(1.2533e-4 / np.sqrt(13), rel=0.1)   # sigma from 61 poses: +-5 %
    # noise-free, creeping at 3 mm/s along x: the median sits at t = 25 ms, 75 um from the first pose
    u = initial_position_uncertainty(_with_object(0.003, noise=0.0), 0.05)
    np.testing.assert_allclose(u, [0.003 * 0.025, 0.0, 0.0], atol=1e-9)
    # no median (a hand moving at the start): the first pose, off by the per-pose noise
    assert float(np.mean(initial_position_uncertainty(_with_object(0.0), None))) == pytest.approx(1e-4, rel=0.1)
