"""Control steps/s of the batched simulation (20 Hz policy steps, each 15 physics steps of the
300 Hz PD), on 1 and 2 threads, with and without the tactile skin model, and the overhead ratio.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST python benchmarks/sim_throughput.py [--envs 128] [--steps 100]

Each env starts from its own scripted grasp of a randomly scaled training cylinder and receives
small random relative actions (the policy's action scale), so contacts look like the task's.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import mujoco
import numpy as np

from tactile_iht import constants as C
from tactile_iht.sim.batch import BatchSim
from tactile_iht.sim.grasp import scripted_grasp
from tactile_iht.sim.objects import TRAIN_SHAPES
from tactile_iht.sim.scene import SceneConfig, build_model
from tactile_iht.tactile.pointcloud import sample_object_cloud
from tactile_iht.tactile.skin import SkinModel
from tactile_iht.transforms import angular_velocity


def make_envs(n: int, seed: int):
    rng = np.random.default_rng(seed)
    models, states, clouds, areas = [], [], [], []
    for i in range(n):
        cfg = SceneConfig(object="cylinder_train", scale=TRAIN_SHAPES[i % len(TRAIN_SHAPES)][0], length_scale=TRAIN_SHAPES[i % len(TRAIN_SHAPES)][1],
                          object_mass=float(rng.uniform(0.1, 0.35)), friction=float(rng.uniform(0.5, 1.5)))
        m = build_model(cfg)
        d = mujoco.MjData(m)
        g = scripted_grasp(m, d, rng, joint_noise=0.05)
        models.append(m)
        states.append((d.qpos.copy(), d.qvel.copy(), g.target))
        pc = sample_object_cloud(m, 500, seed=i)
        clouds.append(pc.points)
        areas.append(pc.area)
    return models, states, np.stack(clouds), np.array(areas)


def run(models, states, clouds, areas, nthread: int, tactile: bool, steps: int, seed: int) -> float:
    sim = BatchSim(models, nthread=nthread, seed=seed)
    for d, (qpos, qvel, _) in zip(sim.datas, states):
        d.qpos[:] = qpos
        d.qvel[:] = qvel
    sim.forward()
    target = np.stack([s[2] for s in states])
    skin = SkinModel(clouds, areas) if tactile else None
    out = np.zeros((sim.n, C.NUM_TAXELS, 3), np.float32)
    prev_pos, prev_quat = sim.obj_pos.copy(), sim.obj_quat.copy()

    def post(ids, rng):
        v = (sim.obj_pos[ids] - prev_pos[ids]) / C.CONTROL_DT
        w = angular_velocity(prev_quat[ids], sim.obj_quat[ids], C.CONTROL_DT)
        out[ids] = skin.observe(sim.obj_pos[ids], sim.obj_rot[ids], sim.pad_pos[ids], sim.pad_rot[ids], v, w,
                                env_ids=ids, rng=rng)
        prev_pos[ids] = sim.obj_pos[ids]
        prev_quat[ids] = sim.obj_quat[ids]

    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        a = rng.uniform(-0.3, 0.3, target.shape)
        target = np.clip(target + a / 24.0, C.JOINT_LOWER, C.JOINT_UPPER)
        sim.step(target, post_step=post if tactile else None)
    dt = time.perf_counter() - t0
    sim.close()
    return sim.n * steps / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=128)
    ap.add_argument("--steps", type=int, default=100, help="control steps per measurement")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t = time.perf_counter()
    envs = make_envs(args.envs, args.seed)
    print(f"built {args.envs} grasped envs in {time.perf_counter() - t:.1f} s")
    rows = []
    for nthread in (1, 2):
        base = run(*envs, nthread=nthread, tactile=False, steps=args.steps, seed=args.seed)
        tac = run(*envs, nthread=nthread, tactile=True, steps=args.steps, seed=args.seed)
        rows.append((nthread, base, tac))
    print(f"\n| threads | control steps/s (no tactile) | with tactile | tactile overhead |")
    print(f"|---|---|---|---|")
    for nthread, base, tac in rows:
        print(f"| {nthread} | {base:,.0f} | {tac:,.0f} | {100 * (base / tac - 1):.1f} % |")
    print(f"\n2-thread / 1-thread speed-up with tactile: {rows[1][2] / rows[0][2]:.2f}x")


if __name__ == "__main__":
    main()
