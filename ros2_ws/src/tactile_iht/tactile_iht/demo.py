"""Foundation demo: the simulated hand grasps an object on the ReSkin pad, runs a scripted
finger-gaiting motion for a few seconds, and prints what happened: object displacement along the
translation axis, tactile activity per taxel, and simulation speed.

    python -m tactile_iht.demo [--object cylinder] [--seconds 4] [--tilt 0]
"""
from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from . import constants as C
from .sim.grasp import scripted_grasp
from .sim.objects import object_names
from .sim.scene import SceneConfig, SceneIndex, build_model
from .tactile.pointcloud import sample_object_cloud
from .tactile.skin import SkinModel
from .transforms import angular_velocity


def scripted_gait(t: float, base: np.ndarray) -> np.ndarray:
    """A 1 Hz middle-finger sweep (abduction j0 plus a lift on j1) over the grasp targets."""
    target = base.copy()
    phase = 2 * np.pi * 1.0 * t
    target[4] = base[4] + 0.35 * np.sin(phase)          # middle finger abduction sweeps across
    target[5] = base[5] + 0.12 * max(0.0, np.cos(phase))  # and presses on the return stroke
    return np.clip(target, C.JOINT_LOWER, C.JOINT_UPPER)


def run(object_name: str, seconds: float, tilt_deg: float, seed: int = 0) -> dict:
    model = build_model(SceneConfig(object=object_name, tilt_deg=tilt_deg))
    data = mujoco.MjData(model)
    idx = SceneIndex.of(model)
    grasp = scripted_grasp(model, data, np.random.default_rng(seed))
    cloud = sample_object_cloud(model, 500, seed=seed)
    skin = SkinModel(cloud.points[None], cloud.area, seed=seed)
    start = data.xpos[idx.obj_body].copy()
    n_ctrl = int(round(seconds * C.POLICY_HZ))
    active = np.zeros((C.NUM_TAXELS, 3))
    prev_pos, prev_quat = start.copy(), data.xquat[idx.obj_body].copy()
    t0 = time.perf_counter()
    for k in range(n_ctrl):
        data.ctrl[idx.act_hand] = scripted_gait(k * C.CONTROL_DT, grasp.target)
        mujoco.mj_step(model, data, C.SUBSTEPS)
        pos, quat = data.xpos[idx.obj_body].copy(), data.xquat[idx.obj_body].copy()
        v = (pos - prev_pos) / C.CONTROL_DT
        w = angular_velocity(prev_quat, quat, C.CONTROL_DT)
        s = skin.observe(pos[None], data.xmat[idx.obj_body].reshape(1, 3, 3), data.xpos[idx.pad_body][None],
                         data.xmat[idx.pad_body].reshape(1, 3, 3), v[None], w[None], noise=False)[0]
        active += s != 0
        prev_pos, prev_quat = pos, quat
    wall = time.perf_counter() - t0
    disp = data.xpos[idx.obj_body] - start
    return dict(object=object_name, seconds=seconds, tilt=tilt_deg, touching=grasp.touching,
                displacement=disp, activity=active / n_ctrl, control_steps_per_s=n_ctrl / wall,
                physics_steps_per_s=n_ctrl * C.SUBSTEPS / wall)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--object", default="cylinder", choices=object_names())
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--tilt", type=float, default=0.0, help="hand tilt, degrees")
    args = ap.parse_args(argv)
    r = run(args.object, args.seconds, args.tilt)
    d = r["displacement"]
    print(f"object {r['object']}, {r['seconds']:.1f} s simulated, tilt {r['tilt']:.0f} deg; grasp touches {', '.join(r['touching'])}")
    print(f"object displacement along the translation axis (world +y): {100 * d[1]:+.2f} cm "
          f"(x {100 * d[0]:+.2f} cm, z {100 * d[2]:+.2f} cm)")
    print("tactile activity per taxel (fraction of 20 Hz samples with a non-zero S_x / S_y / S_z):")
    for k in range(C.NUM_TAXELS):
        a = r["activity"][k]
        print(f"  taxel {k + 1:2d}: {a[0]:.2f} / {a[1]:.2f} / {a[2]:.2f}")
    print(f"speed: {r['control_steps_per_s']:.0f} control steps/s ({r['physics_steps_per_s']:.0f} physics steps/s, one env)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
