"""BatchSim steps every env exactly like a lone MjData would (threads change nothing)."""
import mujoco
import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.sim.batch import BatchSim
from tactile_iht.sim.grasp import scripted_grasp
from tactile_iht.sim.scene import SceneConfig, SceneIndex, build_model


def test_batch_matches_serial_stepping_and_hook_runs_in_threads():
    cfg = SceneConfig(object="cylinder")
    m = build_model(cfg)
    d = mujoco.MjData(m)
    g = scripted_grasp(m, d)
    sim = BatchSim([build_model(cfg) for _ in range(4)], nthread=2)
    for bd in sim.datas:
        bd.qpos[:] = d.qpos
        bd.qvel[:] = d.qvel
    rng = np.random.default_rng(0)
    targets = g.target + rng.uniform(-0.05, 0.05, (4, 16))
    seen = []
    sim.step(np.clip(targets, C.JOINT_LOWER, C.JOINT_UPPER), post_step=lambda ids, r: seen.extend(ids.tolist()))
    assert sorted(seen) == [0, 1, 2, 3]
    idx = SceneIndex.of(m)
    for i in range(4):
        ref = mujoco.MjData(m)
        ref.qpos[:] = d.qpos
        ref.qvel[:] = d.qvel
        ref.ctrl[idx.act_hand] = np.clip(targets[i], C.JOINT_LOWER, C.JOINT_UPPER)
        mujoco.mj_step(m, ref, C.SUBSTEPS)
        np.testing.assert_allclose(sim.q[i], ref.qpos[idx.qpos_hand], atol=1e-12)
        np.testing.assert_allclose(sim.obj_pos[i], ref.xpos[idx.obj_body], atol=1e-12)
        rot = ref.xmat[idx.obj_body].reshape(3, 3)
        np.testing.assert_allclose(sim.obj_angvel[i], rot @ ref.qvel[idx.obj_dof + 3:idx.obj_dof + 6], atol=1e-12)
    with pytest.raises(ValueError, match="non-finite"):
        sim.step(np.full((4, 16), np.nan))
    sim.close()


def test_com_offset_moves_the_center_of_mass():
    m = build_model(SceneConfig(object="cylinder_train", com_offset=(0.0, 0.0, 0.01)))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    idx = SceneIndex.of(m)
    rot = d.xmat[idx.obj_body].reshape(3, 3)
    np.testing.assert_allclose(d.xipos[idx.obj_body] - d.xpos[idx.obj_body], rot @ [0, 0, 0.01], atol=1e-9)
