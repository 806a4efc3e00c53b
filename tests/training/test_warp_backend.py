"""The MuJoCo Warp backend, on the CPU in a tiny configuration, against CPU MuJoCo as the reference
(same models, same commands): Warp computes in float32, so the two agree to float32 accuracy.
IHT_WARP_DEVICE=cuda:0 runs the same tests on a GPU (benchmarks/warp_gpu.sh)."""
import os

import numpy as np
import pytest

from tactile_iht import constants as C
from tactile_iht.envs.config import EnvConfig
from tactile_iht.envs.iht_env import IHTEnv, cylinders_to_capsules
from tactile_iht.sim.batch import BatchSim
from tactile_iht.sim.scene import SceneConfig, build_model, reset_data
from tactile_iht.sim.warp_batch import WarpBatchSim

DEVICE = os.environ.get("IHT_WARP_DEVICE", "cpu")


def two_models():
    """Two envs that differ in object scale, mass and friction (per-world fields)."""
    ms = [build_model(SceneConfig(object="cylinder_train", scale=s, object_mass=m, friction=f))
          for s, m, f in ((1.0, 0.2, 1.0), (0.9, 0.3, 2.0))]
    for m in ms:
        cylinders_to_capsules(m)
    return ms


def start(sim, q0):
    for i, (m, d) in enumerate(zip(sim.models, sim.datas)):
        reset_data(m, d, q0)
        sim.ctrl[i] = q0
        sim.sync_from_host(i)


def test_warp_matches_cpu_mujoco_per_world():
    q0 = np.asarray(C.HOME_POSE, dtype=np.float64)
    cpu, gpu = BatchSim(two_models(), nthread=1), WarpBatchSim(two_models(), device=DEVICE)
    # the fields that differ between the envs are per-world on the device, each world its own values
    assert {"geom_size", "body_mass", "geom_friction", "actuator_gainprm"} <= set(gpu.batched)
    for i, m in enumerate(gpu.models):
        assert np.allclose(gpu.m.geom_friction.numpy()[i], m.geom_friction, rtol=1e-6)
        assert np.allclose(gpu.m.body_mass.numpy()[i], m.body_mass, rtol=1e-6)
    for sim in (cpu, gpu):
        start(sim, q0)
    assert np.allclose(gpu.obj_pos, cpu.obj_pos)           # the host state, forwarded by the reset
    rng = np.random.default_rng(0)
    # world 1 gets stiffer PD gains than world 0, edited on the host as the env's reset does
    for sim in (cpu, gpu):
        sim.models[1].actuator_gainprm[:, 0] *= 1.5
        sim.models[1].actuator_biasprm[:, 1] *= 1.5
        sim.sync_from_host(1)
    for k in range(3):
        ctrl = q0 + rng.uniform(-0.3, 0.3, (2, 16))
        force = rng.normal(0, 0.5, (2, 3))
        for sim in (cpu, gpu):
            sim.set_object_force(force)
            sim.step(np.clip(ctrl, C.JOINT_LOWER, C.JOINT_UPPER))
        assert np.abs(gpu.q - cpu.q).max() < 2e-3, k
        assert np.abs(gpu.obj_pos - cpu.obj_pos).max() < 2e-4, k
        assert np.abs(gpu.tau - cpu.tau).max() < 2e-3, k
        assert np.allclose(gpu.obj_rot, cpu.obj_rot, atol=2e-3)
    # and the worlds really differ (stiffer gains, other object): not one world copied twice
    assert np.abs(gpu.q[0] - gpu.q[1]).max() > 1e-3
    cpu.close()
    gpu.close()


def test_warp_env_is_the_cpu_env_to_float32():
    """IHTEnv on both backends, full randomization, pushes and the skin model: the same draws,
    the same observations up to float32 rounding of the physics."""
    envs = [IHTEnv(EnvConfig(num_envs=2, seed=3, tactile=True, backend=b, warp_device=DEVICE, nthread=1))
            for b in ("cpu", "warp")]
    obs = [e.reset(seed=3)[0] for e in envs]
    assert np.allclose(obs[0]["obs"], obs[1]["obs"], atol=1e-6)
    rng = np.random.default_rng(1)
    for _ in range(3):
        a = rng.uniform(-1, 1, (2, 16))
        out = [e.step(a) for e in envs]
        (o_cpu, r_cpu, *_), (o_gpu, r_gpu, *_) = out
        # (measured: obs within 2e-5, priv within 5e-3 (velocities), while a step changes obs by 0.07-0.1)
        assert np.abs(o_cpu["obs"] - o_gpu["obs"]).max() < 1e-3
        assert np.abs(o_cpu["priv"] - o_gpu["priv"]).max() < 2e-2
        assert np.allclose(r_cpu, r_gpu, rtol=1e-3, atol=2e-3)
        assert np.mean(o_cpu["tactile_hist"] == o_gpu["tactile_hist"]) > 0.99
    for e in envs:
        e.close()


def test_warp_refuses_what_it_cannot_batch():
    with pytest.raises(ValueError, match="backend must be one of"):
        EnvConfig(num_envs=1, backend="tpu").validate()
    ms = two_models()
    ms[1].geom_condim[:] = 1            # contact dimensionality is shared by every world on the device
    with pytest.raises(ValueError, match="geom_condim"):
        WarpBatchSim(ms, device=DEVICE)
    # buffers too small for the object landing on the pad: an error, not silently dropped contacts
    sim = WarpBatchSim(two_models(), device=DEVICE, nconmax=2, njmax=4)
    start(sim, np.asarray(C.HOME_POSE, dtype=np.float64))
    with pytest.raises(RuntimeError, match="nconmax .2. or njmax .4."):
        sim.step(nstep=10)
