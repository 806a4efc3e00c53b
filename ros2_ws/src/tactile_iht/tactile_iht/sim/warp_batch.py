"""The GPU backend: the same N worlds as BatchSim, stepped together by MuJoCo Warp.

`WarpBatchSim` is a drop-in for `BatchSim` (same arrays, same `step`/`forward`/`sync_from_host`/
`set_object_force`), so `IHTEnv(EnvConfig(backend="warp"))` runs the training env unchanged on
top of it. The per-env MjModel/MjData copies stay on the host as the place where randomization and
resets are written (they are the CPU backend's too); `sync_from_host(i)` copies env i's edited
model fields and state into world i on the device.

One Warp model serves every world. The model fields that differ between the host models (scale,
mass, COM, friction, and the PD gains drawn at every reset) become per-world ("batched") fields; a
difference in any other field the device uses is refused at construction, naming the field, so a
world never runs with another world's physics. The device computes in float32 (CPU MuJoCo: float64).

Runs wherever warp-lang runs: on a CUDA GPU for training (thousands of worlds), and on the CPU,
slowly, for the tests here. The arrays come back to the host after every control step, where the
skin model, rewards and observations run as on the CPU backend.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

import mujoco
import numpy as np

from .batch import BatchSim

# Edited per env after construction (PD gains at every reset; torque scale overlays), so batched
# even when every env starts with the same values.
EDITED_AFTER_BUILD = ("actuator_gainprm", "actuator_biasprm", "actuator_forcerange")
# Shared fields that only island sleeping reads (off unless opt.enableflags has mjENBL_SLEEP): the
# object's rotational dof length follows its scale, and may differ between worlds.
SLEEP_ONLY = ("dof_length",)
NCONMAX = 64
"""Contacts per world (a grasp has 10-20; the device's buffers are sized once)."""
NJMAX = 256
"""Constraint rows per world (pyramidal contact: 4 per contact, plus joint limits)."""


class WarpUnavailable(RuntimeError):
    """mujoco_warp (and warp-lang) cannot be imported."""


def import_warp():
    try:
        import mujoco_warp as mjw
        import warp as wp
        wp.config.log_level = max(wp.config.log_level, wp.LOG_WARNING)   # no line per kernel module loaded
    except ImportError as e:
        raise WarpUnavailable(f"the MuJoCo Warp backend needs the packages mujoco-warp and warp-lang "
                              f"(requirements.txt pins them; {e}). Use backend='cpu'.") from None
    return wp, mjw


def _model_fields() -> tuple[list[str], list[str]]:
    """Warp Model array fields taken from the MjModel of the same name: (batchable, shared-only)."""
    from mujoco_warp._src import types, warp_util
    batchable, shared = [], []
    for f in dataclasses.fields(types.Model):
        if not warp_util.is_array_spec(f.type) or not hasattr(mujoco.MjModel, f.name):
            continue
        (batchable if getattr(f.type, "shape", ())[:1] == ("*",) else shared).append(f.name)
    return batchable, shared


def _differs(models: Sequence[mujoco.MjModel], name: str) -> bool:
    first = np.asarray(getattr(models[0], name))
    return any(not np.array_equal(first, np.asarray(getattr(m, name))) for m in models[1:])


class WarpBatchSim(BatchSim):
    """BatchSim on MuJoCo Warp. `device` is a warp device ("cuda:0", "cpu"); None = warp's default."""

    def __init__(self, models: Sequence[mujoco.MjModel], seed: int = 0, device: str | None = None,
                 nconmax: int = NCONMAX, njmax: int = NJMAX):
        wp, mjw = import_warp()
        super().__init__(models, nthread=1, seed=seed)   # host arrays and copies; no thread pool
        self.wp, self.mjw = wp, mjw
        self.device = wp.get_device(device)
        self.nconmax, self.njmax = int(nconmax), int(njmax)
        O = mjw.OverflowType
        self._fatal = int(O.NEFC | O.NJMAX_NNZ | O.BROADPHASE | O.NARROWPHASE | O.CCD)
        batchable, shared = _model_fields()
        sleeping = any(m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP for m in self.models)
        for name in shared:
            if (sleeping or name not in SLEEP_ONLY) and _differs(self.models, name):
                raise ValueError(f"the env models differ in {name!r}, which MuJoCo Warp shares between worlds; "
                                 "per-env edits are limited to the batchable fields (geom, body, actuator parameters)")
        for name in ("gravity", "timestep", "integrator", "cone", "iterations"):
            if len({np.asarray(getattr(m.opt, name)).tobytes() for m in self.models}) > 1:
                raise ValueError(f"the env models differ in opt.{name}, which this backend shares between worlds")
        self.batched = sorted({n for n in batchable if n in EDITED_AFTER_BUILD or _differs(self.models, n)})
        m0 = self.models[0]
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(m0, batch_sizes={name: self.n for name in self.batched})
            self.d = mjw.put_data(m0, self.datas[0], nworld=self.n, nconmax=self.nconmax, njmax=self.njmax)
        self.m.opt.warn_overflow = 0   # _map raises instead of printing
        for name in self.batched:
            self._upload_model(name, np.arange(self.n))
        self._xfrc = np.zeros((self.n, m0.nbody, 6))
        self._ctrl_all = np.stack([d.ctrl for d in self.datas])
        self._upload_state(np.arange(self.n))

    # ------------------------------------------------------------------------------ host -> device
    def _set_rows(self, arr, ids: np.ndarray, values: np.ndarray) -> None:
        host = arr.numpy()                     # a view on the CPU, a copy on a GPU
        host[ids] = values.reshape((len(ids),) + host.shape[1:])
        arr.assign(host)

    def _upload_model(self, name: str, ids: np.ndarray) -> None:
        self._set_rows(getattr(self.m, name), ids, np.stack([np.asarray(getattr(self.models[i], name)) for i in ids]))

    def _upload_state(self, ids: np.ndarray) -> None:
        d, hosts = self.d, [self.datas[i] for i in ids]
        for name in ("qpos", "qvel", "qacc_warmstart", "ctrl") + (("act",) if self.models[0].na else ()):
            self._set_rows(getattr(d, name), ids, np.stack([getattr(h, name) for h in hosts]))
        self._set_rows(d.time, ids, np.array([h.time for h in hosts]))
        self._xfrc[ids] = np.stack([h.xfrc_applied for h in hosts])
        self._ctrl_all[ids] = np.stack([h.ctrl for h in hosts])

    def sync_from_host(self, ids) -> None:
        """The host models or data of envs `ids` were edited (a reset, new PD gains): copy them to
        their worlds (one transfer per field for all of them)."""
        ids = np.atleast_1d(np.asarray(ids, dtype=np.int64))
        for name in self.batched:
            self._upload_model(name, ids)
        self._upload_state(ids)
        for i in ids:
            self._gather(i)                     # the host data was forwarded by the reset

    def set_object_force(self, force: np.ndarray) -> None:
        self._xfrc[:, self.idx.obj_body, :3] = force

    # ------------------------------------------------------------------------------ stepping
    def _map(self, nstep: int, post: Callable | None) -> None:
        wp, mjw, d = self.wp, self.mjw, self.d
        self._ctrl_all[:, self.idx.act_hand] = self.ctrl
        d.ctrl.assign(self._ctrl_all)
        d.xfrc_applied.assign(self._xfrc)
        with wp.ScopedDevice(self.device):
            if nstep > 0:
                for _ in range(nstep):
                    mjw.step(self.m, d)
            else:
                mjw.forward(self.m, d)
        flags = int(np.bitwise_or.reduce(d.overflow.numpy())) & self._fatal
        if flags:
            raise RuntimeError(f"MuJoCo Warp ran out of buffer space ({mjw.OverflowType(flags)!r}): contacts or "
                               f"constraints were dropped; pass a larger nconmax ({self.nconmax}) or njmax "
                               f"({self.njmax}) to WarpBatchSim")
        self._gather_all()
        if post is not None:
            post(np.arange(self.n), self._rngs[0])

    def _gather_all(self) -> None:
        d, ix = self.d, self.idx
        qpos, qvel = d.qpos.numpy().astype(np.float64), d.qvel.numpy().astype(np.float64)
        xpos, xmat = d.xpos.numpy().astype(np.float64), d.xmat.numpy().astype(np.float64).reshape(self.n, -1, 3, 3)
        self.q[:] = qpos[:, ix.qpos_hand]
        self.qd[:] = qvel[:, ix.dof_hand]
        self.tau[:] = d.actuator_force.numpy()[:, ix.act_hand]
        self.pad_pos[:] = xpos[:, ix.pad_body]
        self.pad_rot[:] = xmat[:, ix.pad_body]
        self.tip_pos[:] = xpos[:, ix.tip_bodies]
        if self.has_object:
            b = ix.obj_body
            self.obj_pos[:] = xpos[:, b]
            self.obj_quat[:] = d.xquat.numpy()[:, b]
            self.obj_rot[:] = xmat[:, b]
            v = qvel[:, ix.obj_dof:ix.obj_dof + 6]
            self.obj_linvel[:] = v[:, :3]
            self.obj_angvel[:] = np.einsum("nij,nj->ni", xmat[:, b], v[:, 3:])
