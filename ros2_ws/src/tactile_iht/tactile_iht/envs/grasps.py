"""Grasp caches: initial (hand pose, object pose) pairs the environment resets to.

Generation follows the release's procedure (facts 1.6) on this project's scene: perturb a canonical
grasp (the scripted ramp-curl-squeeze of tactile_iht.sim.grasp, with joint noise and an object
offset along both palm axes), settle, and keep the grasp only if it passes the release's tests:
every fingertip within 0.10 m of the object origin, >= 2 fingertips touching the object, the object
touching the palm pad, and the object at resting height on the pad; plus two of ours: it drifted
< 5 mm during the final 1 s settle and its axis lies within 15 deg of the translation direction.

One file per object, ``tactile_iht/data/grasps/<object>.npz``: scales (S,), hand_q (S, K, 16) rad
CAN, target (S, K, 16), obj_pos (S, K, 3) world m, obj_quat (S, K, 4) wxyz.

    python -m tactile_iht.envs.grasps --object cylinder_train --per-scale 32
"""
from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ..sim.grasp import scripted_grasp
from ..sim.objects import get_object
from ..sim.scene import FINGERTIP_BODIES, SceneConfig, build_model, pad_pose_world

DATA_DIR = Path(__file__).resolve().parent.parent / "data" / "grasps"
TIP_RANGE = 0.10
MAX_DRIFT = 0.005
MAX_AXIS_TILT_DEG = 15.0


def cache_path(obj: str, data_dir: Path | None = None) -> Path:
    return Path(data_dir or DATA_DIR) / f"{obj}.npz"


@dataclass
class GraspCache:
    scales: np.ndarray     # (S,)
    hand_q: np.ndarray     # (S, K, 16)
    target: np.ndarray     # (S, K, 16)
    obj_pos: np.ndarray    # (S, K, 3)
    obj_quat: np.ndarray   # (S, K, 4)

    @staticmethod
    def load(obj: str, data_dir: Path | None = None) -> "GraspCache":
        p = cache_path(obj, data_dir)
        get_object(obj)
        if not p.is_file():
            raise FileNotFoundError(f"no grasp cache for object {obj!r} at {p}; generate it with "
                                    f"`python -m tactile_iht.envs.grasps --object {obj}`")
        z = np.load(p)
        return GraspCache(*(z[k] for k in ("scales", "hand_q", "target", "obj_pos", "obj_quat")))

    def nearest_scale(self, scale: float) -> int:
        return int(np.argmin(np.abs(self.scales - scale)))

    def sample(self, scale_idx: int, rng: np.random.Generator):
        k = int(rng.integers(self.hand_q.shape[1]))
        return (self.hand_q[scale_idx, k], self.target[scale_idx, k], self.obj_pos[scale_idx, k],
                self.obj_quat[scale_idx, k])


def check_grasp(model: mujoco.MjModel, data: mujoco.MjData, g, scale: float, obj: str) -> bool:
    """The keep tests (module docstring)."""
    spec = get_object(obj)
    tips = np.array([data.xpos[model.body(n).id] for n in FINGERTIP_BODIES])
    if np.any(np.linalg.norm(tips - g.obj_pos, axis=1) > TIP_RANGE * max(1.0, spec.half_length / 0.135)):
        return False
    if sum(n in g.touching for n in FINGERTIP_BODIES) < 2 or "reskin_pad" not in g.touching:
        return False
    pad_pos, pad_rot = pad_pose_world()
    z_pad = (pad_rot.T @ (g.obj_pos - pad_pos))[2]
    if z_pad < 0.5 * spec.rest_height * scale or g.drift > MAX_DRIFT:
        return False
    axis = data.xmat[model.body("object").id].reshape(3, 3)[:, 2]
    return abs(axis[1]) > np.cos(np.deg2rad(MAX_AXIS_TILT_DEG))


def generate_scale(obj: str, scale: float, n_keep: int, seed: int, max_tries: int | None = None,
                   joint_noise: float = 0.08) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    out = []
    tries = 0
    max_tries = max_tries or 6 * n_keep
    while len(out) < n_keep and tries < max_tries:
        tries += 1
        mass = float(rng.uniform(0.10, 0.35)) if obj == "cylinder_train" else None
        model = build_model(SceneConfig(object=obj, scale=scale, object_mass=mass))
        data = mujoco.MjData(model)
        off = (float(rng.uniform(-0.015, -0.005)), float(rng.uniform(-0.02, 0.02)))
        g = scripted_grasp(model, data, rng, joint_noise=joint_noise, obj_offset=off)
        if check_grasp(model, data, g, scale, obj):
            out.append((g.hand_q, g.target, g.obj_pos, g.obj_quat))
    if len(out) < n_keep:
        raise RuntimeError(f"only {len(out)} of {n_keep} grasps passed for {obj} at scale {scale} in {tries} tries")
    return tuple(np.array([o[i] for o in out]) for i in range(4))


def generate(obj: str, per_scale: int, scales=None, seed: int = 0, nthread: int = 2,
             data_dir: Path | None = None) -> Path:
    spec = get_object(obj)
    scales = list(scales if scales is not None else spec.scales)
    with ThreadPoolExecutor(nthread) as pool:
        res = list(pool.map(lambda a: generate_scale(obj, a[1], per_scale, seed * 1000 + a[0]), enumerate(scales)))
    arrays = {k: np.stack([r[i] for r in res]).astype(np.float32 if k != "hand_q" else np.float64)
              for i, k in enumerate(("hand_q", "target", "obj_pos", "obj_quat"))}
    p = cache_path(obj, data_dir)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(p, scales=np.asarray(scales, np.float64), **arrays)
    return p


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--object", default="cylinder_train", help="object name, or 'all'")
    ap.add_argument("--per-scale", type=int, default=32, help="grasps kept per nominal scale")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="directory (default: the package data dir)")
    a = ap.parse_args(argv)
    objs = ["cylinder_train", "cylinder", "hammer", "screwdriver", "bottle"] if a.object == "all" else [a.object]
    for o in objs:
        t = time.time()
        p = generate(o, a.per_scale, seed=a.seed, nthread=a.nthread, data_dir=a.out)
        print(f"{o}: {p} ({time.time() - t:.1f} s)")


if __name__ == "__main__":
    main()
