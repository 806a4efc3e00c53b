"""N independent MuJoCo worlds stepped together on CPU threads (the bindings release the GIL).

Each env has its own MjModel copy, so per-env randomization (scale, mass, friction, PD gains) is
an in-place edit. One `step` advances every env by one control period (SUBSTEPS physics steps of
1/300 s, the PD running inside each) and gathers the state every consumer needs into arrays.
A `post_step(env_ids, rng)` hook runs inside the worker threads right after their chunk is stepped
(the tactile model goes there, so it is parallel too).
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Sequence

import mujoco
import numpy as np

from .. import constants as C
from .scene import SceneIndex


class BatchSim:
    """Arrays (CAN order where it applies), refreshed by `step`/`forward`:
    q, qd, tau: (N, 16) rad, rad/s, N*m (actuator force); obj_pos (N, 3) m, obj_quat (N, 4) wxyz,
    obj_rot (N, 3, 3), obj_linvel (N, 3) m/s world, obj_angvel (N, 3) rad/s world;
    pad_pos (N, 3), pad_rot (N, 3, 3); tip_pos (N, 4, 3) fingertip body origins."""

    def __init__(self, models: Sequence[mujoco.MjModel], nthread: int = 2, seed: int = 0):
        if len(models) == 0:
            raise ValueError("BatchSim needs at least one model")
        self.models = list(models)
        self.datas = [mujoco.MjData(m) for m in self.models]
        self.idx = SceneIndex.of(self.models[0])
        if any(m.nq != self.models[0].nq or m.nu != self.models[0].nu for m in self.models):
            raise ValueError("every env model must have the same structure (nq, nu)")
        self.n = len(self.models)
        self.nthread = max(1, int(nthread))
        self.chunks = [c for c in np.array_split(np.arange(self.n), self.nthread) if len(c)]
        self._rngs = [np.random.default_rng([seed, k]) for k in range(len(self.chunks))]
        self._pool = ThreadPoolExecutor(self.nthread) if self.nthread > 1 else None
        n = self.n
        self.ctrl = np.zeros((n, C.NUM_JOINTS))
        self.q = np.zeros((n, C.NUM_JOINTS))
        self.qd = np.zeros((n, C.NUM_JOINTS))
        self.tau = np.zeros((n, C.NUM_JOINTS))
        self.obj_pos = np.zeros((n, 3))
        self.obj_quat = np.tile([1.0, 0, 0, 0], (n, 1))
        self.obj_rot = np.tile(np.eye(3), (n, 1, 1))
        self.obj_linvel = np.zeros((n, 3))
        self.obj_angvel = np.zeros((n, 3))
        self.pad_pos = np.zeros((n, 3))
        self.pad_rot = np.tile(np.eye(3), (n, 1, 1))
        self.tip_pos = np.zeros((n, 4, 3))
        self.has_object = self.idx.obj_body >= 0

    # -----------------------------------------------------------------------------------------
    def _gather(self, i: int) -> None:
        d, ix = self.datas[i], self.idx
        self.q[i] = d.qpos[ix.qpos_hand]
        self.qd[i] = d.qvel[ix.dof_hand]
        self.tau[i] = d.actuator_force[ix.act_hand]
        self.pad_pos[i] = d.xpos[ix.pad_body]
        self.pad_rot[i] = d.xmat[ix.pad_body].reshape(3, 3)
        self.tip_pos[i] = d.xpos[ix.tip_bodies]
        if self.has_object:
            b = ix.obj_body
            self.obj_pos[i] = d.xpos[b]
            self.obj_quat[i] = d.xquat[b]
            rot = d.xmat[b].reshape(3, 3)
            self.obj_rot[i] = rot
            v = d.qvel[ix.obj_dof:ix.obj_dof + 6]
            self.obj_linvel[i] = v[:3]
            self.obj_angvel[i] = rot @ v[3:]   # free-joint angular velocity is in the body frame

    def _run_chunk(self, k: int, nstep: int, post: Callable | None) -> None:
        act = self.idx.act_hand
        for i in self.chunks[k]:
            m, d = self.models[i], self.datas[i]
            d.ctrl[act] = self.ctrl[i]
            if nstep > 0:
                mujoco.mj_step(m, d, nstep)
            else:
                mujoco.mj_forward(m, d)
            self._gather(i)
        if post is not None:
            post(self.chunks[k], self._rngs[k])

    def _map(self, nstep: int, post: Callable | None) -> None:
        if self._pool is None:
            for k in range(len(self.chunks)):
                self._run_chunk(k, nstep, post)
        else:
            for f in [self._pool.submit(self._run_chunk, k, nstep, post) for k in range(len(self.chunks))]:
                f.result()

    def step(self, ctrl: np.ndarray | None = None, nstep: int = C.SUBSTEPS,
             post_step: Callable[[np.ndarray, np.random.Generator], None] | None = None) -> None:
        """Hold `ctrl` (N, 16) joint targets (rad, CAN order) for nstep physics steps in every env."""
        if ctrl is not None:
            ctrl = np.asarray(ctrl, dtype=np.float64)
            if ctrl.shape != self.ctrl.shape:
                raise ValueError(f"ctrl must have shape {self.ctrl.shape}, got {ctrl.shape}")
            if not np.all(np.isfinite(ctrl)):
                raise ValueError("ctrl contains non-finite joint targets")
            self.ctrl[:] = ctrl
        self._map(nstep, post_step)

    def sync_from_host(self, ids) -> None:
        """The models or data of envs `ids` were edited in place (a reset, new PD gains): refresh
        their arrays. (On this backend the copies are the simulation; the Warp backend uploads them.)"""
        for i in np.atleast_1d(ids):
            self._gather(int(i))

    def set_object_force(self, force: np.ndarray) -> None:
        """(N, 3) world-frame force on each env's object body (N), held until changed."""
        for d, f in zip(self.datas, np.asarray(force, dtype=np.float64)):
            d.xfrc_applied[self.idx.obj_body, :3] = f

    def forward(self) -> None:
        """Recompute derived quantities and refresh the arrays without stepping."""
        self._map(0, None)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
