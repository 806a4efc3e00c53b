"""The tool's prediction of the recorded streams: engine rollout (replay.py) followed by its own
sensor-side models, and the residuals real - predicted per channel group.

Groups: "q" (N, 16) rad; "obj" (K, 6) object position m and orientation error rotation vector rad;
"tac" (L, 48) tesla (16 taxels x bx, by, bz)."""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .. import constants as C
from ..tactile.field_model import FieldModel, FieldModelConfig
from ..transforms import angular_velocity, wxyz_to_xyzw
from ..sim.world import WorldConfig, make_skin, reset_skin_noise
from ..sim.sensor_effects import SIGMA_XT, TAU0, backlash_offset, crosstalk_kernel  # noqa: F401 (the tool's sensor formulas)
from .replay import STAMP_TOL, EngineParams, Replayer, SimOut


def step_index(t_sim: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index of the first rollout sample at or after each time t (stamps within STAMP_TOL of a step
    are that step: recorded stamps are integer ns, the rollout's grid float)."""
    return np.clip(np.searchsorted(t_sim, np.asarray(t) - STAMP_TOL), 0, len(t_sim) - 1)


@dataclass
class SensorParams:
    """Sensor-side candidate parameters (defaults = no effect)."""

    sensor_delay: float = 0.0                                            # s, joint-state stream
    backlash: np.ndarray = field(default_factory=lambda: np.zeros(16))  # rad half-width per joint
    backlash_tau: float = TAU0                                           # N*m, width of the side switch
    crosstalk: float = 0.0                                               # fraction leaked from neighbours
    hysteresis: float = 0.0                                              # T, play half-width
    drift: float = 0.0                                                   # T/s, common linear drift
    inv_saturation: float = 0.0                                          # 1/T; saturation level L = 1/x

    def copy(self) -> "SensorParams":
        return copy.deepcopy(self)


@dataclass
class State:
    engine: EngineParams = field(default_factory=EngineParams)
    sensor: SensorParams = field(default_factory=SensorParams)

    def copy(self) -> "State":
        return State(self.engine.copy(), self.sensor.copy())


def play(x: np.ndarray, h: float) -> np.ndarray:
    """Play (backlash) operator of half-width h along axis 0, vectorised over the other axes."""
    y = np.empty_like(x)
    y[0] = x[0]
    lo, hi = x - h, x + h
    for k in range(1, len(x)):
        y[k] = np.clip(y[k - 1], lo[k], hi[k])
    return y


class Channel:
    """One recording's replay and prediction (the ideal tactile field is kept on each rollout)."""

    def __init__(self, rep: Replayer):
        self.rep = rep
        self.rec = rep.rec
        self.skin = self.fm = None
        if self.rec.has_tactile:
            # sim_node's own skin and field models (sim.world), configured as the recording says
            # (its labels: seed; n_points from the world's configuration), without the white noise
            wc = WorldConfig(object=rep.cfg.object, n_points=int(self.rec.meta.get("n_points", WorldConfig.n_points)))
            seed = int(self.rec.meta.get("seed", wc.seed))
            self.skin = make_skin(rep.base, wc.n_points, seed)
            reset_skin_noise(self.skin, seed)
            self.fm = FieldModel(FieldModelConfig(noise_t=[0.0, 0.0, 0.0]), seed=seed)
            self.fm.reset(seed)

    def ideal_field(self, sim: SimOut) -> np.ndarray:
        """(L, 16, 3) tesla at the recorded tactile times, computed as sim_node's world does: the
        object's velocity finite-differenced since the previous tactile sample (since the start for
        the first one), the skin's signals, the field model's deterministic part."""
        t = self.rec.t_tac
        k = step_index(sim.t, t)
        pos, quat = sim.obj_pos[k], sim.obj_quat[k]
        rots = Rotation.from_quat(wxyz_to_xyzw(quat)).as_matrix()
        n = len(t)
        t_prev = np.concatenate([[sim.t[0]], t[:-1]])
        pos_prev = np.vstack([sim.obj_pos[:1], pos[:-1]])
        quat_prev = np.vstack([sim.obj_quat[:1], quat[:-1]])
        h = np.maximum(t - t_prev, self.rep.dt)
        lin = (pos - pos_prev) / h[:, None]
        ang = np.array([angular_velocity(quat_prev[i], quat[i], h[i]) for i in range(n)])
        S = self.skin.continuous(pos, rots, np.tile(self.rep.pad_pos, (n, 1)),
                                 np.tile(self.rep.pad_rot, (n, 1, 1)), lin, ang, env_ids=np.zeros(n, np.int64))
        return np.stack([self.fm.sample(S[i].astype(np.float64))[0] for i in range(n)])

    def predict(self, sim: SimOut, st: State) -> dict[str, np.ndarray]:
        rec, sen, rep = self.rec, st.sensor, self.rep
        out = {}
        t = rec.t_js - sen.sensor_delay
        q = sim.at("q", t) + np.asarray(st.engine.encoder_offset, float)   # the encoders read link + offset
        if np.any(sen.backlash != 0):
            # the link rests on the side of the gap the transmitted load pushes it to
            tau = sim.link_torque(rep.idx.dof_hand)
            k = step_index(sim.t, t)
            q = q - backlash_offset(sen.backlash, tau[k], sen.backlash_tau)
        out["q"] = q
        if rec.has_object:
            out["obj_pos"] = sim.at("obj_pos", rec.t_pose)
            k = step_index(sim.t, rec.t_pose)
            out["obj_quat"] = sim.obj_quat[k]
        if rec.has_tactile:
            if sim.field is None:       # the rollout's ideal field, computed once (a rollout is one recording's)
                sim.field = self.ideal_field(sim)
            f = sim.field
            f = f.reshape(len(f), -1) if f.ndim == 3 else f
            if sen.crosstalk:
                K = crosstalk_kernel()
                f3 = f.reshape(len(f), 16, 3)
                f = (f3 + sen.crosstalk * np.einsum("ki,tia->tka", K, f3)).reshape(len(f), -1)
            if sen.hysteresis > 0:
                f = play(f, sen.hysteresis)
            if sen.drift:
                f = f + sen.drift * (rec.t_tac - rec.t_tac[0])[:, None]
            if sen.inv_saturation > 0:
                L = 1.0 / sen.inv_saturation
                f = np.clip(f, -L, L)
            out["tac"] = f
        return out

    def residual(self, pred: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        rec = self.rec
        r = {"q": np.nan_to_num(rec.q - pred["q"])}
        if rec.has_object:
            rot = Rotation.from_quat(wxyz_to_xyzw(rec.obj_quat)) * Rotation.from_quat(wxyz_to_xyzw(pred["obj_quat"])).inv()
            r["obj"] = np.column_stack([rec.obj_pos - pred["obj_pos"], rot.as_rotvec()])
        if rec.has_tactile:
            r["tac"] = rec.field.reshape(len(rec.field), -1) - pred["tac"]
        return r


def noise_floor(r: np.ndarray, floor: float) -> np.ndarray:
    """Per-column white-noise std of a residual from its second differences (smooth mismatch
    cancels; var(d2 r) = 6 sigma^2), robustly (MAD), so the kinks a dynamic mismatch leaves at the
    20 Hz command steps do not inflate it."""
    d2 = np.diff(r, 2, axis=0)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0) * 1.4826
    return np.maximum(mad / np.sqrt(6.0), floor)


FLOORS = {"q": C.RAD_PER_TICK / np.sqrt(12), "obj": 2e-5, "tac": 5e-8}
