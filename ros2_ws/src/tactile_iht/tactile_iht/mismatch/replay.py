"""Replay recorded commands through the core scene, with the tool's own parameterization of the
engine-side candidate effects (independent of how the benchmark's truth simulator applies them).

The tool model is `build_spec(SceneConfig)` plus, per joint, two zero-command velocity actuators:
`mm_fric_*` (force clamped to +-Fc: the tool's saturated-linear Coulomb law, regularisation
velocity V0) and `mm_visc_*` (unclamped: viscous b*qd); the pad geom gets contact priority so a
pad friction edit acts on the object-pad pair alone; with an object, a dormant internal slide
mass (1e-6 kg) is attached so a sloshing candidate can be switched on without changing the
model's structure; that child also keeps the object from being compiled as a "simple" body, so the
mass and COM candidates can be edited into the compiled model (scene.set_body_inertial). Rollouts
use `mujoco.rollout` (native, threaded): the command is the recorded 20 Hz target held at 300 Hz
(PD inside each step), shifted by the candidate actuation delay with linear blending between whole
physics steps.
"""
from __future__ import annotations

import copy
import threading
from dataclasses import dataclass, field

import mujoco
import mujoco.rollout
import numpy as np
from scipy.spatial.transform import Rotation

from .. import constants as C
from ..pd import apply_to_model
from ..sim.grasp import scripted_grasp
from ..sim.scene import (SceneConfig, SceneIndex, build_model, build_spec, gravity_vector, offset_com_in_spec,
                         reset_data, set_body_inertial)
from ..transforms import wxyz_to_xyzw, xyzw_to_wxyz
from .recording import Recording, initial_position_uncertainty

V0 = 0.02            # rad/s: the tool's Coulomb regularisation velocity
DORMANT_MASS = 1e-6  # kg
DORMANT_HZ = 30.0    # a dormant internal mass sits on a stiff spring (never reaches its travel limit)
PREROLL_S = 0.2
SIM_START_TOL = 0.5 * C.RAD_PER_TICK + 1e-9  # rad: a recording whose first joint sample is the simulator's
                      # start within half an encoder tick (sim_node reports ticks by default)
STAMP_TOL = 1e-6      # s: a command stamped within this of a physics step's start acts from that step
                      # (stamps are integer ns, the grid is float: 0.05 s - 1/300 s is 46666667 ns)
# A window's measured start state: local quadratic fits, of the joint angles over +-JOINT_FIT_S (11
# samples at 300 Hz) and of the object pose over +-OBJECT_FIT_S (48 poses at 240 Hz). Chosen on a
# clean 20 s graph bag (seed 40), windowed residual at 0.25 s windows: line fits over +-25 ms gave
# q 7.7x / obj 1.5x noise; the object's quadratic over +-0.1 s obj 1.1x; joints' quadratic over
# +-17 ms with the recorded velocity q 3.5x (the line's slope 4.9x, +-33 ms 4.3x)
JOINT_FIT_S = 0.017
OBJECT_FIT_S = 0.1
FIT_DEG = 2
SIGMA_QD_MIN = 1e-3   # rad/s: the least joint-velocity uncertainty of a window's measured start


@dataclass
class EngineParams:
    """Engine-side candidate parameters (no-effect values are the defaults). Arrays in CAN order."""

    act_delay: float = 0.0                                                  # s
    torque_scale: np.ndarray = field(default_factory=lambda: np.ones(16))  # actual / nominal PD torque
    coulomb: np.ndarray = field(default_factory=lambda: np.zeros(16))      # N*m
    viscous: np.ndarray = field(default_factory=lambda: np.zeros(16))      # N*m*s/rad
    encoder_offset: np.ndarray = field(default_factory=lambda: np.zeros(16))  # rad, reading - link angle
    tilt: np.ndarray = field(default_factory=lambda: np.zeros(2))          # rad, gravity rotation about world x, y
    mass_scale: float = 1.0                                                 # object mass factor
    com_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))    # m, object frame
    pad_friction: float | None = None                                      # object-pad sliding friction
    internal_mass: float = 0.0                                              # kg moving inside the object
    internal_freq: float = 3.0                                              # Hz of the internal mode

    def copy(self) -> "EngineParams":
        return copy.deepcopy(self)


def needs_structure(p: "EngineParams") -> bool:
    """True if the candidate needs the structured model (a moved COM or a moving internal mass):
    every other candidate runs on sim_node's own model structure, bit for bit."""
    return p.internal_mass > 0 or bool(np.any(np.asarray(p.com_offset) != 0))


def tool_model(cfg: SceneConfig, internal: bool = True) -> mujoco.MjModel:
    """internal: attach the dormant internal mass (only with an object). Without it the model is
    sim_node's (`build_model`) plus zero-gain actuators and the pad's contact priority, which change
    nothing in a step; the dormant body changes the object's mass-matrix structure (no longer a
    "simple" body), and that alone moved the replay of a sim_node bag by 1.7 mrad in 8 s."""
    spec = build_spec(cfg)
    prefixes = ("ff", "mf", "rf", "th")
    links = ("base", "proximal", "medial", "distal")
    for kind in ("fric", "visc"):
        for i in range(C.NUM_JOINTS):
            a = spec.add_actuator(name=f"mm_{kind}_{i}", target=f"{prefixes[i // 4]}j_{links[i % 4]}",
                                  trntype=mujoco.mjtTrn.mjTRN_JOINT)
            a.set_to_velocity(kv=0.0)
            a.ctrlrange = [-1.0, 1.0]
            a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE if kind == "fric" else mujoco.mjtLimited.mjLIMITED_FALSE
            a.forcerange = [-1.0, 1.0]
    spec.geom("pad_col").priority = 1
    if cfg.object != "none" and internal:
        body = spec.body("object")
        w = body.add_body(name="mm_internal", pos=[0, 0, 0])
        w.add_joint(name="mm_internal_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1],
                    range=[-0.02, 0.02], limited=mujoco.mjtLimited.mjLIMITED_TRUE, stiffness=0.0, damping=0.0)
        w.add_geom(name="mm_internal_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.003, 0, 0],
                   mass=DORMANT_MASS, contype=0, conaffinity=0, rgba=[0, 0, 1, 0.2])
    if cfg.object != "none" and any(cfg.com_offset):
        offset_com_in_spec(spec, cfg.com_offset)   # as build_model does
    model = spec.compile()
    idx = SceneIndex.of(model)
    apply_to_model(model, cfg.gains, idx.act_hand)
    if cfg.object != "none" and internal:
        j = model.joint("mm_internal_slide").id
        w = 2 * np.pi * DORMANT_HZ
        model.jnt_stiffness[j] = DORMANT_MASS * w ** 2
        model.dof_damping[model.jnt_dofadr[j]] = 2 * 0.7 * DORMANT_MASS * w
    return model


def grid_origin(t_js: np.ndarray, dt: float) -> float:
    """The time of the physics step nearest the first joint state, on the grid the joint states are
    sampled on: the first stamp moved by the median phase of all stamps relative to it (modulo dt).
    Joint states come from the 300 Hz PD loop (the robot's driver, sim_node's physics), so their
    stamps lie on its grid up to jitter; anchoring the replay on the first stamp alone put the
    generator's jittered recordings (first stamp 0.4-0.6 ms after the truth's grid) on a shifted
    grid, a third of the 20 Hz commands one step early or late: 1.5 mrad on a clean free recording,
    26x noise, `unexplained`. Exact stamps (sim_node) give the first stamp."""
    t = np.asarray(t_js, float)
    t0 = float(t[0])
    for _ in range(3):   # re-centred on the estimate: the first stamp's own jitter would wrap the tails
        t0 += float(np.median(np.mod(t - t0 + 0.5 * dt, dt) - 0.5 * dt))
    return t0 - dt * round((t0 - float(t[0])) / dt)   # the grid point nearest the first stamp


def tilted_gravity(tilt_deg: float, tilt) -> np.ndarray:
    """(3,) m/s^2, world frame: the scene's gravity (scene.gravity_vector) turned by the tilt effect's
    (about world x, about world y) rad, x first. The replay and the overlay both use it."""
    ax, ay = tilt
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    return ry @ rx @ gravity_vector(tilt_deg)


def _poly_fit(t: np.ndarray, y: np.ndarray, t0: float, deg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares polynomial of degree deg in (t - t0) per column: (value at t0, slope at t0,
    their standard errors). Fewer than deg + 2 samples: the nearest sample, zero slope, infinite
    errors."""
    ok = np.all(np.isfinite(y), axis=1)
    t, y = t[ok], y[ok]
    if len(t) < deg + 2:
        k = int(np.argmin(np.abs(t - t0))) if len(t) else None
        a = y[k].copy() if k is not None else np.full(y.shape[1], np.nan)
        return a, np.zeros(y.shape[1]), np.full(y.shape[1], np.inf), np.full(y.shape[1], np.inf)
    X = np.stack([(t - t0) ** i for i in range(deg + 1)], 1)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    r = y - X @ coef
    s2 = np.sum(r ** 2, axis=0) / (len(t) - deg - 1)
    inv = np.linalg.inv(X.T @ X)
    return coef[0], coef[1], np.sqrt(s2 * inv[0, 0]), np.sqrt(s2 * inv[1, 1])


class Replayer:
    """Replays one recording. `run([EngineParams, ...])` -> list of SimOut on the physics grid
    (nthread rollout threads per call; callable from several threads at once).

    window_s: None replays the whole recording from its initial state; a length in seconds cuts
    it into consecutive windows of that many physics steps (multiple shooting): window 0 starts
    from the whole replay's initial state, every later one from the state measured at its start
    (`measured_state`: joint angles and velocities, object pose and velocity from local quadratic
    fits of the recorded streams, the contact solver's warm start from that state), each runs the
    recorded commands through its steps, and the SimOut is the windows' outputs laid end to end
    (the sample at a window's start is its measured start state)."""

    def __init__(self, cfg: SceneConfig, rec: Recording, nthread: int = 2, window_s: float | None = None):
        self.cfg, self.rec = cfg, rec
        if rec.has_object and cfg.object == "none":
            raise ValueError(f"{rec.name} has an object pose stream but the scene config has object 'none'")
        self.base = tool_model(cfg, internal=False)   # sim_node's structure: most candidates
        # the structured model (COM and internal-mass candidates): its extra slide joint comes last
        self.base_x = tool_model(cfg, internal=True) if rec.has_object else None
        m = self.base
        self.nthread = max(1, nthread)
        self._tls = threading.local()          # per calling thread: rollout datas, mj_setConst scratch
        self.idx = SceneIndex.of(m)
        self.fric = np.array([m.actuator(f"mm_fric_{i}").id for i in range(16)])
        self.visc = np.array([m.actuator(f"mm_visc_{i}").id for i in range(16)])
        self.kp, self.kd, self.tau_max = cfg.gains.arrays()
        self.dt = m.opt.timestep
        self.t0 = grid_origin(rec.t_js, self.dt)
        self.nstep = int(np.ceil(rec.duration / self.dt)) + 2
        self.t_grid = self.t0 + self.dt * np.arange(1, self.nstep + 1)
        self.t_out = np.concatenate([[self.t0], self.t_grid])   # rollout outputs: initial state, then each step
        d = mujoco.MjData(m)
        # initial state: the median of the first 50 ms if the hand is at rest there (denoises the
        # encoder and mocap readings), else the first sample
        first = rec.t_js <= self.t0 + 0.05
        still = np.nanmax(np.nanstd(rec.q[first], axis=0)) < 5e-4
        q0 = np.nanmedian(rec.q[first], axis=0) if still else np.array(
            [np.interp(self.t0, rec.t_js[np.isfinite(rec.q[:, j])], rec.q[np.isfinite(rec.q[:, j]), j]) for j in range(16)])
        pos = quat = None
        if rec.has_object:
            fp = rec.t_pose <= rec.t_pose[0] + 0.05
            pos = np.median(rec.obj_pos[fp], axis=0) if still else rec.obj_pos[0]
            self.sigma_pos0 = initial_position_uncertainty(rec, 0.05 if still else None)
            quat = (xyzw_to_wxyz(Rotation.from_quat(wxyz_to_xyzw(rec.obj_quat[fp])).mean().as_quat()) if still
                    else rec.obj_quat[np.argmin(np.abs(rec.t_pose - self.t0))])   # wxyz; mean: sign-invariant
        reset_data(m, d, q0, pos, quat)
        d.ctrl[self.idx.act_hand] = rec.q_cmd[0]
        # contact solver warm start: from holding the first command for PREROLL_S (the recording
        # starts at rest); the replay itself starts from the measured state
        dw = mujoco.MjData(m)
        reset_data(m, dw, q0, pos, quat)
        dw.ctrl[self.idx.act_hand] = rec.q_cmd[0]
        if rec.has_object:
            mujoco.mj_step(m, dw, int(round(PREROLL_S / m.opt.timestep)))
        self.warmstart = dw.qacc_warmstart.copy()
        self.sim_start = self._simulator_start(d)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state0 = np.zeros(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, self.state0, spec)
        self.pad_pos = d.xpos[self.idx.pad_body].copy()
        self.pad_rot = d.xmat[self.idx.pad_body].reshape(3, 3).copy()
        mx = self.base_x
        self.internal_body = mx.body("mm_internal").id if rec.has_object else -1
        self.internal_jnt = mx.joint("mm_internal_slide").id if rec.has_object else -1
        if mx is not None and (mx.jnt_qposadr[self.internal_jnt] != m.nq or mx.jnt_dofadr[self.internal_jnt] != m.nv
                               or mx.nu != m.nu):
            raise RuntimeError("the structured tool model must only append the internal slide joint")
        self.set_window(window_s)

    # ------------------------------------------------------------------------------------------
    def set_window(self, window_s: float | None) -> None:
        """None: the whole recording from its initial state; else windows of round(window_s / dt)
        physics steps (at least one), each from the measured state at its start. Rollouts made
        before a change are not this replay's any more (fit.Problem caches them: build a new one)."""
        if window_s is not None and not (np.isfinite(window_s) and window_s > 0):
            raise ValueError(f"replay window must be a positive number of seconds, got {window_s!r}")
        self.window_s = None
        self.starts = np.array([0])
        self.win_len = self.nstep
        if window_s is None or int(round(window_s / self.dt)) >= self.nstep:
            self.win_states = self.state0[None]
            self.win_sigma = [None]
            self.win_warm = self.warmstart[None]
            return
        L = max(1, int(round(window_s / self.dt)))
        self.window_s, self.win_len = L * self.dt, L
        self.starts = np.arange(0, self.nstep, L)
        states, sig, warm = [self.state0], [None], [self.warmstart]
        for k in self.starts[1:]:
            st, sg, wm = self.measured_state(int(k))
            states.append(st), sig.append(sg), warm.append(wm)
        self.win_states, self.win_sigma, self.win_warm = np.array(states), sig, np.array(warm)

    @property
    def windowed(self) -> bool:
        return self.window_s is not None

    def measured_state(self, k: int) -> tuple[np.ndarray, dict, np.ndarray]:
        """The state at grid sample k (time t_out[k]) from the recording, on `base`: (FULLPHYSICS
        state, standard errors {"q", "qd", "pos", "rot", "lin", "ang"}, contact warm start).
        Joint angles: a quadratic through the joint samples within JOINT_FIT_S; joint velocities:
        the recorded velocity stream interpolated there (where it is finite; else the quadratic's
        slope); object position and linear velocity: a quadratic through the poses within
        OBJECT_FIT_S; orientation and angular velocity: a quadratic through the rotation vectors
        relative to the nearest pose (world frame), the angular velocity turned into the free
        joint's body frame. The warm start is the contact solver's solution at that state
        (mj_forward repeated with its own acceleration as warm start), with the command held there."""
        rec, m, ix = self.rec, self.base, self.idx
        t = float(self.t_out[k])
        near = np.abs(rec.t_js - t) <= JOINT_FIT_S
        q, qd, se_q, se_qd = _poly_fit(rec.t_js[near], rec.q[near], t, FIT_DEG)
        if not np.all(np.isfinite(q)):   # a joint without samples here: the nearest finite one
            for j in np.flatnonzero(~np.isfinite(q)):
                ok = np.isfinite(rec.q[:, j])
                q[j] = rec.q[ok, j][np.argmin(np.abs(rec.t_js[ok] - t))]
                qd[j], se_q[j], se_qd[j] = 0.0, np.inf, np.inf
        for j in range(16):   # the hand's own velocity stream where it has one (its noise: the fit's error)
            okd = np.isfinite(rec.qd[:, j]) & near
            if okd.sum() >= 2:
                qd[j] = np.interp(t, rec.t_js[okd], rec.qd[okd, j])
        sig = {"q": np.minimum(se_q, 1e-2), "qd": np.maximum(np.minimum(se_qd, 1.0), SIGMA_QD_MIN)}
        pos = quat = None
        lin = ang_w = np.zeros(3)
        if rec.has_object:
            npose = np.abs(rec.t_pose - t) <= OBJECT_FIT_S
            pos, lin, se_p, se_l = _poly_fit(rec.t_pose[npose], rec.obj_pos[npose], t, FIT_DEG)
            tp, qu = rec.t_pose[npose], rec.obj_quat[npose]
            c = int(np.argmin(np.abs(tp - t))) if len(tp) else int(np.argmin(np.abs(rec.t_pose - t)))
            Rc = Rotation.from_quat(wxyz_to_xyzw(qu[c] if len(tp) else rec.obj_quat[c]))
            rv = (Rotation.from_quat(wxyz_to_xyzw(qu)) * Rc.inv()).as_rotvec() if len(tp) else np.zeros((0, 3))
            a, ang_w, se_r, se_w = _poly_fit(tp, rv, t, FIT_DEG) if len(tp) else (np.zeros(3), np.zeros(3), np.full(3, np.inf), np.full(3, np.inf))
            R = Rotation.from_rotvec(a) * Rc
            quat = xyzw_to_wxyz(R.as_quat())
            sig.update(pos=np.minimum(se_p, 1e-2), lin=np.minimum(se_l, 0.1), rot=np.minimum(se_r, 0.1),
                       ang=np.minimum(se_w, 1.0))
        d = mujoco.MjData(m)
        reset_data(m, d, q, pos, quat)
        d.qvel[ix.dof_hand] = qd
        if rec.has_object:
            d.qvel[ix.obj_dof:ix.obj_dof + 3] = lin
            d.qvel[ix.obj_dof + 3:ix.obj_dof + 6] = R.inv().apply(ang_w)   # free joint: body frame
        d.ctrl[ix.act_hand] = self.held_command(np.array([t]))[0]
        d.time = t - self.t0
        d.qacc_warmstart[:] = 0.0
        for _ in range(3):
            mujoco.mj_forward(m, d)
            d.qacc_warmstart[:] = d.qacc
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.zeros(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, state, spec)
        return state, sig, d.qacc_warmstart.copy()

    def _simulator_start(self, d: mujoco.MjData) -> bool:
        """A recording that starts where the simulator starts (sim_node's episode: the scripted grasp
        of sim.grasp on sim.scene.build_model, then one step on the held target) is replayed from
        that exact state and warm start, not from the measured one (which lacks the velocities,
        the contact forces and the solver's warm start: 2.4 mrad on the joints within 6 s without
        the warm start alone). Recognised by its first joint sample (within SIM_START_TOL); else
        False and the measured state stays. Mutates d."""
        rec, m, ix = self.rec, self.base, self.idx
        if not np.all(np.isfinite(rec.q[0])):
            return False
        ms = build_model(self.cfg)
        ds = mujoco.MjData(ms)
        si = SceneIndex.of(ms)
        if (si.obj_body >= 0) != rec.has_object:
            return False
        scripted_grasp(ms, ds)
        if np.any(rec.t_cmd <= self.t0 - self.dt + STAMP_TOL):
            ds.ctrl[si.act_hand] = self.held_command(np.array([self.t0 - self.dt]))[0]
        mujoco.mj_step(ms, ds)
        if np.max(np.abs(ds.qpos[si.qpos_hand] - rec.q[0])) > SIM_START_TOL:
            return False
        mujoco.mj_resetData(m, d)
        d.qpos[ix.qpos_hand], d.qvel[ix.dof_hand] = ds.qpos[si.qpos_hand], ds.qvel[si.dof_hand]
        if rec.has_object:
            d.qpos[ix.obj_qpos:ix.obj_qpos + 7] = ds.qpos[si.obj_qpos:si.obj_qpos + 7]
            d.qvel[ix.obj_dof:ix.obj_dof + 6] = ds.qvel[si.obj_dof:si.obj_dof + 6]
        d.ctrl[ix.act_hand] = ds.ctrl[si.act_hand]
        mujoco.mj_forward(m, d)
        self.warmstart = np.zeros(m.nv)
        self.warmstart[:ms.nv] = ds.qacc_warmstart   # the tool's extra (dormant) dof comes last
        return True

    # ------------------------------------------------------------------------------------------
    def _scratch(self, structured: bool = False) -> tuple[list[mujoco.MjData], mujoco.MjData]:
        """This thread's rollout datas and mj_setConst scratch for one model structure (run() may be
        called from several threads at once: an MjData is used by one thread at a time)."""
        t = self._tls
        if not hasattr(t, "datas"):
            t.datas, t.const = {}, {}
        if structured not in t.datas:
            m = self.base_x if structured else self.base
            t.datas[structured] = [mujoco.MjData(m) for _ in range(self.nthread)]
            t.const[structured] = mujoco.MjData(m)
        return t.datas[structured], t.const[structured]

    def _to_structured(self, states: np.ndarray) -> np.ndarray:
        """Initial states of `base` (..., nstate) as states of `base_x` (the internal slide at rest,
        appended)."""
        m, mx = self.base, self.base_x
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        d, dx = mujoco.MjData(m), mujoco.MjData(mx)
        flat = np.asarray(states).reshape(-1, np.shape(states)[-1])
        out = np.zeros((len(flat), mujoco.mj_stateSize(mx, spec)))
        for i, st in enumerate(flat):
            mujoco.mj_setState(m, d, st, spec)
            dx.time = d.time
            dx.qpos[:m.nq], dx.qpos[m.nq:] = d.qpos, 0.0
            dx.qvel[:m.nv], dx.qvel[m.nv:] = d.qvel, 0.0
            mujoco.mj_getState(mx, dx, out[i], spec)
        return out.reshape(np.shape(states)[:-1] + (out.shape[1],))

    def held_command(self, t: np.ndarray) -> np.ndarray:
        """Zero-order hold of the recorded targets at times t. (n, 16). Before the first recorded
        command the first command is assumed (the hand was holding it: a recording starts at rest)."""
        rec = self.rec
        k = np.searchsorted(rec.t_cmd, np.asarray(t) + STAMP_TOL, side="right") - 1
        return rec.q_cmd[np.clip(k, 0, len(rec.t_cmd) - 1)].copy()

    def control(self, act_delay: float) -> np.ndarray:
        """(nstep, nu) controls; step k integrates from t_grid[k] - dt."""
        t_start = self.t_grid - self.dt
        n = np.floor(act_delay / self.dt)
        a = act_delay / self.dt - n
        u = (1 - a) * self.held_command(t_start - n * self.dt) + a * self.held_command(t_start - (n + 1) * self.dt)
        ctrl = np.zeros((self.nstep, self.base.nu))
        ctrl[:, self.idx.act_hand] = u
        return ctrl

    def model_for(self, p: EngineParams) -> mujoco.MjModel:
        structured = self.rec.has_object and needs_structure(p)
        m = copy.copy(self.base_x if structured else self.base)
        ia = self.idx.act_hand
        s = np.asarray(p.torque_scale, float)
        m.actuator_gainprm[ia, 0] = s * self.kp
        m.actuator_biasprm[ia, 1] = -s * self.kp
        m.actuator_biasprm[ia, 2] = -s * self.kd
        m.actuator_forcerange[ia] = np.stack([-s * self.tau_max, s * self.tau_max], 1)
        # encoder offset o: the PD servos the reading q + o, tau = s kp (target - q - o) - s kd qd
        m.actuator_biasprm[ia, 0] = -s * self.kp * np.asarray(p.encoder_offset, float)
        fc = np.maximum(np.asarray(p.coulomb, float), 0.0)
        m.actuator_gainprm[self.fric, 0] = fc / V0
        m.actuator_biasprm[self.fric, 2] = -fc / V0
        m.actuator_forcerange[self.fric] = np.stack([-fc, fc], 1)
        b = np.asarray(p.viscous, float)
        m.actuator_gainprm[self.visc, 0] = b
        m.actuator_biasprm[self.visc, 2] = -b
        m.opt.gravity[:] = self.gravity(p)
        if self.rec.has_object:
            if p.pad_friction is not None:
                m.geom_friction[self.idx.pad_geom, 0] = p.pad_friction
            ob = self.idx.obj_body
            if not structured:   # sim_node's structure: the object's mass and inertia, its COM stays
                set_body_inertial(m, ob, mass=self.base.body_mass[ob] * p.mass_scale,
                                  inertia=self.base.body_inertia[ob] * p.mass_scale, data=self._scratch()[1])
                return m
            mi = max(p.internal_mass, DORMANT_MASS)
            m.body_mass[self.internal_body] = mi
            m.body_inertia[self.internal_body] = 0.4 * mi * 0.003 ** 2
            f = p.internal_freq if p.internal_mass > 0 else DORMANT_HZ
            m.jnt_stiffness[self.internal_jnt] = mi * (2 * np.pi * f) ** 2
            m.dof_damping[m.jnt_dofadr[self.internal_jnt]] = 2 * (0.1 if p.internal_mass > 0 else 0.7) * mi * 2 * np.pi * f
            # last: it also recomputes the constants derived from the internal mass (without that, a
            # doubled object mass left a held-out joint residual of 239x noise at its true value; 2.6x now)
            bx = self.base_x
            set_body_inertial(m, ob, mass=bx.body_mass[ob] * p.mass_scale, inertia=bx.body_inertia[ob] * p.mass_scale,
                              ipos=bx.body_ipos[ob] + np.asarray(p.com_offset), data=self._scratch(True)[1])
        return m

    def gravity(self, p: EngineParams) -> np.ndarray:
        return tilted_gravity(self.cfg.tilt_deg, p.tilt)

    def perturb(self, state: np.ndarray, sig: dict | None, rng, sigma_q: float = 5e-5) -> np.ndarray:
        """One draw of a start state within its uncertainty. sig None (the replay's initial state):
        the object position per axis by `sigma_pos0` (recording.initial_position_uncertainty), the
        hand joints by sigma_q (rad; an encoder-noise bound. In the benchmark's contact cases the
        floor is linear in the object perturbation, and the joints' own gives 1-3 % of it). A
        measured window start (sig from `measured_state`): every estimated quantity by its own
        standard error (joint angles at least sigma_q)."""
        out = np.array(state, float)
        ix, a, v = self.idx, 1 + self.idx.obj_qpos, 1 + self.base.nq + self.idx.obj_dof
        if sig is None:
            out[1 + ix.qpos_hand] += rng.normal(0, sigma_q, 16)
            if self.rec.has_object:
                out[a:a + 3] += rng.normal(0, 1, 3) * self.sigma_pos0
            return out
        out[1 + ix.qpos_hand] += rng.normal(0, 1, 16) * np.maximum(sig["q"], sigma_q)
        out[1 + self.base.nq + ix.dof_hand] += rng.normal(0, 1, 16) * sig["qd"]
        if self.rec.has_object:
            out[a:a + 3] += rng.normal(0, 1, 3) * sig["pos"]
            R = Rotation.from_rotvec(rng.normal(0, 1, 3) * sig["rot"]) * Rotation.from_quat(wxyz_to_xyzw(out[a + 3:a + 7]))
            out[a + 3:a + 7] = xyzw_to_wxyz(R.as_quat())
            out[v:v + 3] += rng.normal(0, 1, 3) * sig["lin"]
            out[v + 3:v + 6] += R.inv().apply(rng.normal(0, 1, 3) * sig["ang"])
        return out

    def perturbed_states(self, n: int, sigma_q: float = 5e-5, seed: int = 0) -> np.ndarray:
        """n initial states within the uncertainty of the replay's initial state(s) (`perturb`):
        (n, nstate) for the whole replay, (n, W, nstate) windowed."""
        rng = np.random.default_rng(seed)
        out = np.array([[self.perturb(st, sg, rng, sigma_q) for st, sg in zip(self.win_states, self.win_sigma)]
                        for _ in range(n)])
        return out if self.windowed else out[:, 0]

    def nominal_states(self) -> np.ndarray:
        """The replay's own initial state(s) in `run`'s layout: (1, nstate), windowed (1, W, nstate)."""
        return self.win_states[None] if self.windowed else self.state0[None]

    def rollout_windows(self, models: list, structured: bool, init: np.ndarray, ctrls: list[np.ndarray],
                        starts: np.ndarray, length: int, warm: np.ndarray) -> np.ndarray:
        """Rollouts of `length` steps from grid samples `starts`, one per (model, start):
        init (len(models), W, nstate), ctrls: per model the (nstep, nu) controls of the whole grid
        (a window takes its own steps; past the end the last is held), warm (W, nv).
        -> (len(models), W, length, nstate)."""
        P, W = len(models), len(starts)
        idx = np.minimum(starts[:, None] + np.arange(length)[None], self.nstep - 1)   # (W, L) steps
        control = np.stack([c[idx] for c in ctrls]).reshape(P * W, length, -1)
        state, _ = mujoco.rollout.rollout([mm for mm in models for _ in range(W)], self._scratch(structured)[0],
                                          init.reshape(P * W, -1), control,
                                          initial_warmstart=np.tile(warm, (P, 1)))
        return state.reshape(P, W, length, -1)

    def run(self, params: list[EngineParams], state0: np.ndarray | None = None) -> list["SimOut"]:
        """state0: initial states of `base`, (1 or len(params), nstate) for the whole replay (default:
        self.state0), (1 or len(params), W, nstate) windowed (default: the windows' measured
        starts, `nominal_states`)."""
        models = [self.model_for(p) for p in params]
        delays = sorted({round(p.act_delay, 9) for p in params})
        ctrls = {d: self.control(d) for d in delays}
        init = self.nominal_states() if state0 is None else np.asarray(state0, float)
        if not self.windowed:
            init = init[:, None]                       # one window: the whole recording
        offs = [np.asarray(p.encoder_offset, float) for p in params]
        if any(np.any(o != 0) for o in offs):
            # the initial state is measured (readings): with an encoder offset the links start o short of it
            init = np.array([init[0 if len(init) == 1 else i] for i in range(len(params))])
            for i, o in enumerate(offs):
                init[i][:, 1 + self.idx.qpos_hand] -= o   # every window's start
        out: list[SimOut | None] = [None] * len(params)
        structured = [self.rec.has_object and needs_structure(p) for p in params]
        starts, L = self.starts, self.win_len
        for group in (False, True):   # one rollout per model structure
            ids = [i for i in range(len(params)) if structured[i] == group]
            if not ids:
                continue
            g_init = init[[0 if len(init) == 1 else i for i in ids]]
            warm = self.win_warm
            if group:
                g_init = self._to_structured(g_init)
                warm = np.concatenate([warm, np.zeros((len(warm), self.base_x.nv - self.base.nv))], 1)
            state = self.rollout_windows([models[i] for i in ids], group, g_init,
                                         [ctrls[round(params[i].act_delay, 9)] for i in ids], starts, L, warm)
            m = models[ids[0]]
            nq, nv = m.nq, m.nv
            for k, i in enumerate(ids):
                # windows end to end: each window's start sample is its initial state, then its steps
                full = np.empty((self.nstep + 1, state.shape[-1]))
                for w, k0 in enumerate(starts):
                    n = min(L, self.nstep - int(k0))
                    full[k0] = g_init[k, w]
                    full[k0 + 1:k0 + 1 + n] = state[k, w, :n]
                qpos, qvel = full[:, 1:1 + nq], full[:, 1 + nq:1 + nq + nv]
                o = SimOut(t=self.t_out, q=qpos[:, self.idx.qpos_hand], qd=qvel[:, self.idx.dof_hand],
                           qpos=qpos, qvel=qvel, model=models[i])
                if self.rec.has_object:
                    a = self.idx.obj_qpos
                    o.obj_pos, o.obj_quat = qpos[:, a:a + 3], qpos[:, a + 3:a + 7]
                    v = self.idx.obj_dof
                    o.obj_linvel, o.obj_angvel_body = qvel[:, v:v + 3], qvel[:, v + 3:v + 6]
                out[i] = o
        return out


@dataclass
class SimOut:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    obj_pos: np.ndarray | None = None
    obj_quat: np.ndarray | None = None
    obj_linvel: np.ndarray | None = None
    obj_angvel_body: np.ndarray | None = None
    qpos: np.ndarray | None = None       # (n, nq) full state, for inverse dynamics
    qvel: np.ndarray | None = None
    model: mujoco.MjModel | None = None
    field: np.ndarray | None = None      # the ideal tactile field of this rollout (model.Channel fills it)
    _link_tau: np.ndarray | None = None

    def link_torque(self, hand_dofs: np.ndarray) -> np.ndarray:
        """(n, 16) N*m: torque each hand joint transmits to the links beyond it (inverse dynamics
        of the rollout minus the joint's own armature and damping): the load that decides on which
        side of a backlash gap the link rests."""
        if self._link_tau is None:
            m = self.model
            d = mujoco.MjData(m)
            dt = m.opt.timestep
            qacc = np.gradient(self.qvel, dt, axis=0)
            out = np.empty((len(self.t), len(hand_dofs)))
            arm, dmp = m.dof_armature[hand_dofs], m.dof_damping[hand_dofs]
            for k in range(len(self.t)):
                d.qpos[:], d.qvel[:], d.qacc[:] = self.qpos[k], self.qvel[k], qacc[k]
                mujoco.mj_inverse(m, d)
                out[k] = d.qfrc_inverse[hand_dofs] - arm * qacc[k, hand_dofs] - dmp * self.qvel[k, hand_dofs]
            self._link_tau = out
        return self._link_tau

    def at(self, name: str, t: np.ndarray) -> np.ndarray:
        """Linear interpolation of a (n, ...) output to times t."""
        y = getattr(self, name)
        flat = y.reshape(len(self.t), -1)
        out = np.empty((len(t), flat.shape[1]))
        for c in range(flat.shape[1]):
            out[:, c] = np.interp(t, self.t, flat[:, c])
        return out.reshape((len(t),) + y.shape[1:])
