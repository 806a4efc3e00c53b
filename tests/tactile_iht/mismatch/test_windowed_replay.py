"""The windowed (multiple-shooting) replay re-synchronises from the measured state: a recording made
with the simulator's own model whose object is pushed mid-way by an external force the replay does
not know. The whole replay keeps the push's displacement after it (the object does not come back);
the windowed replay's windows that start after the push return to the recording. The expectation is
the truth simulation's own displacement (the pushed recording against the same run without the push),
not the replay's."""
import mujoco
import numpy as np
import pytest

from tactile_iht.mismatch.model import Channel, State
from tactile_iht.mismatch.recording import Recording
from tactile_iht.mismatch.replay import Replayer
from tactile_iht.mismatch.windows import choose, fixed, parse_replay
from tactile_iht.sim.grasp import scripted_grasp
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model

CFG = SceneConfig(object="cylinder_train")
DUR, PUSH_T, PUSH_S = 3.0, 1.5, 0.05
PUSH_N = np.array([0.0, 15.0, 0.0])   # N on the object, world frame, for PUSH_S (moves it 1-1.5 mm for good)


def _truth(push: bool) -> Recording:
    """sim_node's episode start (scripted grasp, then the held grasp target, commands at 20 Hz from
    t = 0, each acting from the step at its stamp), every step's state recorded (300 Hz, exact)."""
    m = build_model(CFG)
    d = mujoco.MjData(m)
    ix = SceneIndex.of(m)
    scripted_grasp(m, d)
    dt = m.opt.timestep
    n = int(round(DUR / dt))
    t_cmd = np.arange(0.0, DUR, 0.05)
    q_cmd = np.tile(d.ctrl[ix.act_hand].copy(), (len(t_cmd), 1))
    q_cmd[:, 1] += 0.05 * np.sin(2 * np.pi * 0.5 * t_cmd)       # a slow index-finger motion
    q, qd, pos, quat = (np.zeros((n, k)) for k in (16, 16, 3, 4))
    for i in range(n):
        d.ctrl[ix.act_hand] = q_cmd[min(int(np.floor(i * dt / 0.05 + 1e-6)), len(t_cmd) - 1)]
        d.xfrc_applied[ix.obj_body, :3] = PUSH_N if push and PUSH_T <= i * dt < PUSH_T + PUSH_S else 0.0
        mujoco.mj_step(m, d)
        q[i], qd[i] = d.qpos[ix.qpos_hand], d.qvel[ix.dof_hand]
        pos[i], quat[i] = d.qpos[ix.obj_qpos:ix.obj_qpos + 3], d.qpos[ix.obj_qpos + 3:ix.obj_qpos + 7]
    t = dt * np.arange(1, n + 1)
    return Recording(name="push" if push else "nopush", t_cmd=t_cmd, q_cmd=q_cmd, t_js=t, q=q, qd=qd,
                     effort=np.full((n, 16), np.nan), t_pose=t.copy(), obj_pos=pos, obj_quat=quat,
                     meta={"object": CFG.object})


@pytest.fixture(scope="module")
def recs():
    return _truth(True), _truth(False)


def _obj_err(rep: Replayer, rec: Recording) -> np.ndarray:
    """(K,) m: the object position error of the replay at the recording's pose stamps."""
    ch = Channel(rep)
    return np.linalg.norm(ch.residual(ch.predict(rep.run([State().engine])[0], State()))["obj"][:, :3], axis=1)


def test_windowed_replay_resynchronises_after_an_external_push(recs):
    pushed, free = recs
    shift = np.linalg.norm(pushed.obj_pos - free.obj_pos, axis=1)       # the truth's own displacement
    late = pushed.t_pose >= PUSH_T + 0.5
    assert shift[late].min() > 5e-4, shift[late].min()                   # the push moved the object for good
    assert shift[pushed.t_pose < PUSH_T].max() == 0.0
    whole = Replayer(CFG, pushed)
    assert whole.sim_start and not whole.windowed
    e_whole = _obj_err(whole, pushed)
    # the whole replay knows no push: before it, the recording; after it, the push's displacement stays
    assert e_whole[pushed.t_pose < PUSH_T].max() < 1e-6
    assert np.all(e_whole[late] > 0.5 * shift[late]), (e_whole[late].min(), shift[late].min())
    win = Replayer(CFG, pushed, window_s=0.25)
    assert win.windowed and abs(win.window_s - 0.25) < win.dt
    e_win = _obj_err(win, pushed)
    starts = win.t_out[win.starts]
    first_after = starts[np.argmax(starts >= PUSH_T + PUSH_S + 0.1)]     # the first window started after the push
    after = pushed.t_pose >= first_after
    # windows after the push start from the measured (pushed) state: back to the recording, far below the shift
    assert e_win[after].max() < 0.05 * shift[late].min(), (e_win[after].max(), shift[late].min())
    assert np.sqrt(np.mean(e_win[after] ** 2)) < 0.02 * np.sqrt(np.mean(e_whole[after] ** 2))
    # and before the push the windows reproduce the recording too
    assert e_win[pushed.t_pose < PUSH_T].max() < 0.05 * shift[late].min()


def test_a_window_as_long_as_the_recording_is_the_whole_replay(recs):
    rec = recs[1]
    a = Replayer(CFG, rec).run([State().engine])[0]
    b = Replayer(CFG, rec, window_s=2 * DUR)
    assert not b.windowed
    np.testing.assert_array_equal(a.qpos, b.run([State().engine])[0].qpos)
    b.set_window(0.5)
    b.set_window(None)
    np.testing.assert_array_equal(a.qpos, b.run([State().engine])[0].qpos)


def test_auto_keeps_the_whole_replay_of_a_recording_from_the_simulators_start(recs):
    rep = Replayer(CFG, recs[1])
    c = choose([rep], {"q": np.full(16, 2.6e-5), "obj": np.full(6, 2e-5)})
    assert c.window_s is None and c.how == "auto" and "simulator's start" in c.line()


def test_replay_option_values():
    assert parse_replay("auto") == "auto" and parse_replay("Whole") == "whole" and parse_replay("0.5") == 0.5
    for bad in ("abc", "-1", "0", "nan", "inf", "0.01"):
        with pytest.raises(ValueError) as e:
            parse_replay(bad)
        assert "\n" not in str(e.value) and "--replay" in str(e.value)
    assert "windowed, 0.50 s windows" in fixed(0.5).line() and "whole recording" in fixed("whole").line()


def test_cli_refuses_a_bad_replay_value_with_one_line(tmp_path, capsys):
    from tactile_iht.mismatch.__main__ import main
    assert main([str(tmp_path / "missing.npz"), "--out", str(tmp_path / "o"), "--replay", "soon"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--replay" in err, err
    assert not (tmp_path / "o").exists()
