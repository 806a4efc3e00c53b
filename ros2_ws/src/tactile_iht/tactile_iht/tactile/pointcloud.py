"""Object surface point clouds, sampled on an object's collision geoms.

Points are area-uniform on every primitive's surface (box faces, cylinder side and caps, capsule
side and hemispheres, spheres) using a golden-ratio lattice with a random shift, so a cloud of a
few hundred points covers the surface evenly (less sampling noise than i.i.d. points). The cloud
is expressed in the object's body frame and includes the geoms' own offsets, so it works for any
object the scene builds, at any scale.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ..transforms import quat_to_mat

_PHI = (np.sqrt(5.0) - 1.0) / 2.0


@dataclass
class PointCloud:
    points: np.ndarray   # (P, 3) float32, object body frame, m
    area: float          # total sampled surface area, m^2

    @property
    def density(self) -> float:
        """Points per m^2."""
        return self.points.shape[0] / self.area


def _lattice(n: int, rng: np.random.Generator) -> np.ndarray:
    """n points in [0,1)^2: (i + 0.5)/n and frac(i*phi), randomly shifted. (n, 2)."""
    i = np.arange(n)
    u = np.stack([(i + 0.5) / n, (i * _PHI) % 1.0], axis=1)
    return (u + rng.random(2)) % 1.0


def _sphere_dirs(u: np.ndarray) -> np.ndarray:
    z = 1 - 2 * u[:, 0]
    r = np.sqrt(np.clip(1 - z * z, 0, None))
    t = 2 * np.pi * u[:, 1]
    return np.stack([r * np.cos(t), r * np.sin(t), z], axis=1)


def _surfaces(gtype: int, size: np.ndarray) -> list[tuple[float, callable]]:
    """(area, sampler(u (n,2)) -> (n,3) local points) for each surface of a primitive."""
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        a = size[:3]
        out = []
        for axis in range(3):
            o1, o2 = [k for k in range(3) if k != axis]
            area = 4 * a[o1] * a[o2]
            for sign in (-1.0, 1.0):
                def f(u, axis=axis, o1=o1, o2=o2, sign=sign):
                    p = np.empty((u.shape[0], 3))
                    p[:, axis] = sign * a[axis]
                    p[:, o1] = (2 * u[:, 0] - 1) * a[o1]
                    p[:, o2] = (2 * u[:, 1] - 1) * a[o2]
                    return p
                out.append((area, f))
        return out
    if gtype in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
        r, h = size[0], size[1]

        def side(u):
            t = 2 * np.pi * u[:, 0]
            return np.stack([r * np.cos(t), r * np.sin(t), (2 * u[:, 1] - 1) * h], axis=1)
        out = [(2 * np.pi * r * 2 * h, side)]
        for sign in (-1.0, 1.0):
            if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
                def cap(u, sign=sign):
                    rr = r * np.sqrt(u[:, 0])
                    t = 2 * np.pi * u[:, 1]
                    return np.stack([rr * np.cos(t), rr * np.sin(t), np.full(len(u), sign * h)], axis=1)
                out.append((np.pi * r * r, cap))
            else:
                def hemi(u, sign=sign):
                    d = _sphere_dirs(np.stack([u[:, 0] * 0.5, u[:, 1]], axis=1))  # z in [0, 1]
                    d[:, 2] *= sign
                    return r * d + np.array([0, 0, sign * h])
                out.append((2 * np.pi * r * r, hemi))
        return out
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        r = size[0]
        return [(4 * np.pi * r * r, lambda u: r * _sphere_dirs(u))]
    raise ValueError(f"cannot sample a point cloud on geom type {mujoco.mjtGeom(gtype).name}; "
                     "supported: box, cylinder, capsule, sphere")


def sample_primitives(prims, n_points: int, seed: int = 0) -> PointCloud:
    """Sample n_points area-uniformly over primitives given as (mjtGeom type, size (3,), pos (3,),
    quat wxyz (4,)) in a common frame."""
    if n_points < 16:
        raise ValueError(f"n_points must be >= 16, got {n_points}")
    rng = np.random.default_rng(seed)
    surfaces = []
    for gtype, size, pos, quat in prims:
        rot = quat_to_mat(np.asarray(quat, dtype=np.float64))
        for area, f in _surfaces(int(gtype), np.asarray(size, dtype=np.float64)):
            surfaces.append((area, f, rot, np.asarray(pos, dtype=np.float64)))
    if not surfaces:
        raise ValueError("no primitives to sample a point cloud on")
    areas = np.array([s[0] for s in surfaces])
    total = float(areas.sum())
    # Largest-remainder allocation of points to surfaces by area.
    raw = areas / total * n_points
    counts = np.floor(raw).astype(int)
    counts[np.argsort(raw - counts)[::-1][: n_points - counts.sum()]] += 1
    pts = [f(_lattice(c, rng)) @ rot.T + pos for (area, f, rot, pos), c in zip(surfaces, counts) if c > 0]
    return PointCloud(points=np.concatenate(pts).astype(np.float32), area=total)


def sample_object_cloud(model: mujoco.MjModel, n_points: int = 500, seed: int = 0,
                        body: str = "object") -> PointCloud:
    """Sample n_points on the collision surface of `body` (every colliding geom of that body, in
    the body frame). Raises ValueError if the body does not exist, has no colliding geoms or
    n_points < 16."""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise ValueError(f"the scene has no body named {body!r}, so there is no point cloud to sample")
    geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == bid
             and (model.geom_contype[g] or model.geom_conaffinity[g])]
    if not geoms:
        raise ValueError(f"body {body!r} has no colliding geoms to sample a point cloud on")
    prims = [(model.geom_type[g], model.geom_size[g], model.geom_pos[g], model.geom_quat[g]) for g in geoms]
    return sample_primitives(prims, n_points, seed)
