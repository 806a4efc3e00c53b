"""Grasp caches: initial (hand pose, object pose) pairs the environment resets to.

Generation follows the release's procedure (facts 1.6) on this project's scene: perturb a canonical
grasp (the scripted ramp-curl-squeeze of tactile_iht.sim.grasp, with joint noise and an object
offset along both palm axes: along the translation axis over the object's `start_range`, -6.5 to
+0.5 cm for the cylinders, so goals can lie up to 10 cm ahead with the object still on the pad;
offsets that do not hold are rejected below), settle,
and keep the grasp only if it passes the release's tests: every fingertip within 0.10 m of the
object's axis segment (the release measured to the origin, which rejects every grasp of an object
started off-centre), >= 2 fingertips touching the object, the object touching the palm pad, and the
object at resting height on the pad; plus three of ours: it drifted < 5 mm during the final 1 s
settle, its axis lies within 15 deg of the translation direction, and its COM is within 4 cm of the
pad centre along the axis (measured: the test cylinder held with its COM at -9 cm, off the pad,
fell off a hand tilted 20 deg within 120 s while holding still).

One file per object, ``tactile_iht/data/grasps/<object>.npz``: shapes (S, 2) (radius, length
scale), hand_q (S, K, 16) rad CAN, target (S, K, 16), obj_pos (S, K, 3) world m, obj_quat (S, K, 4)
wxyz.

    python -m tactile_iht.envs.grasps --object cylinder_train --per-shape 96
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
MAX_COM_X = 0.04   # m: the COM starts over the pad (edges at +-4.82 cm), so a tilted hand does not tip it off


def cache_path(obj: str, data_dir: Path | None = None) -> Path:
    return Path(data_dir or DATA_DIR) / f"{obj}.npz"


@dataclass
class GraspCache:
    shapes: np.ndarray     # (S, 2) nominal (radius, length) scales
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
        if "shapes" not in z.files:
            raise ValueError(f"grasp cache {p} is from the old format (one uniform scale per entry, no 'shapes'); "
                             f"regenerate it with `python -m tactile_iht.envs.grasps --object {obj}`")
        return GraspCache(*(z[k] for k in ("shapes", "hand_q", "target", "obj_pos", "obj_quat")))

    def nearest_shape(self, radius_scale: float, length_scale: float) -> int:
        return int(np.argmin(np.abs(self.shapes - np.array([radius_scale, length_scale])).sum(-1)))

    def sample(self, scale_idx: int, rng: np.random.Generator):
        k = int(rng.integers(self.hand_q.shape[1]))
        return (self.hand_q[scale_idx, k], self.target[scale_idx, k], self.obj_pos[scale_idx, k],
                self.obj_quat[scale_idx, k])


def distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, 3) points, segment a-b (3,) -> (K,) distances, m."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def check_grasp(model: mujoco.MjModel, data: mujoco.MjData, g, scale: float, obj: str,
                length_scale: float | None = None) -> bool:
    """The keep tests (module docstring)."""
    spec = get_object(obj)
    tips = np.array([data.xpos[model.body(n).id] for n in FINGERTIP_BODIES])
    axis = data.xmat[model.body("object").id].reshape(3, 3)[:, 2]
    half = spec.half_length * (scale if length_scale is None else length_scale)
    if np.any(distance_to_segment(tips, g.obj_pos - half * axis, g.obj_pos + half * axis) > TIP_RANGE):
        return False
    if sum(n in g.touching for n in FINGERTIP_BODIES) < 2 or "reskin_pad" not in g.touching:
        return False
    pad_pos, pad_rot = pad_pose_world()
    z_pad = (pad_rot.T @ (g.obj_pos - pad_pos))[2]
    if z_pad < 0.5 * spec.rest_height * scale or g.drift > MAX_DRIFT:
        return False
    com = g.obj_pos + data.xmat[model.body("object").id].reshape(3, 3) @ model.body_ipos[model.body("object").id]
    if abs((pad_rot.T @ (com - pad_pos))[0]) > MAX_COM_X:
        return False
    return abs(axis[1]) > np.cos(np.deg2rad(MAX_AXIS_TILT_DEG))


def generate_shape(obj: str, shape: tuple[float, float], n_keep: int, seed: int, max_tries: int | None = None,
                   joint_noise: float = 0.08) -> tuple[np.ndarray, ...]:
    """n_keep grasps of `obj` at nominal (radius, length) scales `shape`."""
    rng = np.random.default_rng(seed)
    spec = get_object(obj)
    scale, length_scale = shape
    out = []
    tries = 0
    max_tries = max_tries or 6 * n_keep
    while len(out) < n_keep and tries < max_tries:
        tries += 1
        mass = float(rng.uniform(0.10, 0.35)) if obj == "cylinder_train" else None
        model = build_model(SceneConfig(object=obj, scale=scale, length_scale=length_scale, object_mass=mass))
        data = mujoco.MjData(model)
        off = (float(rng.uniform(-0.015, -0.005)), float(rng.uniform(*spec.start_range)))
        g = scripted_grasp(model, data, rng, joint_noise=joint_noise, obj_offset=off)
        if check_grasp(model, data, g, scale, obj, length_scale):
            out.append((g.hand_q, g.target, g.obj_pos, g.obj_quat))
    if len(out) < n_keep:
        raise RuntimeError(f"only {len(out)} of {n_keep} grasps passed for {obj} at shape {shape} in {tries} tries")
    return tuple(np.array([o[i] for o in out]) for i in range(4))


def generate(obj: str, per_shape: int, shapes=None, seed: int = 0, nthread: int = 2,
             data_dir: Path | None = None) -> Path:
    spec = get_object(obj)
    shapes = [tuple(s) for s in (shapes if shapes is not None else spec.shapes)]
    with ThreadPoolExecutor(nthread) as pool:
        res = list(pool.map(lambda a: generate_shape(obj, a[1], per_shape, seed * 1000 + a[0]), enumerate(shapes)))
    arrays = {k: np.stack([r[i] for r in res]).astype(np.float32 if k != "hand_q" else np.float64)
              for i, k in enumerate(("hand_q", "target", "obj_pos", "obj_quat"))}
    p = cache_path(obj, data_dir)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(p, shapes=np.asarray(shapes, np.float64), **arrays)
    return p


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--object", default="cylinder_train", help="object name, or 'all'")
    ap.add_argument("--per-shape", type=int, default=96, help="grasps kept per nominal (radius, length) shape")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--nthread", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None, help="directory (default: the package data dir)")
    a = ap.parse_args(argv)
    objs = ["cylinder_train", "cylinder", "hammer", "screwdriver", "bottle"] if a.object == "all" else [a.object]
    for o in objs:
        t = time.time()
        p = generate(o, a.per_shape, seed=a.seed, nthread=a.nthread, data_dir=a.out)
        print(f"{o}: {p} ({time.time() - t:.1f} s)")


if __name__ == "__main__":
    main()
