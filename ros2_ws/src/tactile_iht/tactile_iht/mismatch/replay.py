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


@dataclass
class EngineParams:
    """Engine-side candidate parameters (no-effect values are the defaults). Arrays in CAN order."""

    act_delay: float = 0.0                                                  # s
    torque_scale: np.ndarray = field(default_factory=lambda: np.ones(16))  # actual / nominal PD torque
    coulomb: np.ndarray = field(default_factory=lambda: np.zeros(16))      # N*m
    viscous: np.ndarray = field(default_factory=lambda: np.zeros(16))      # N*m*s/rad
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


def tilted_gravity(tilt_deg: float, tilt) -> np.ndarray:
    """(3,) m/s^2, world frame: the scene's gravity (scene.gravity_vector) turned by the tilt effect's
    (about world x, about world y) rad, x first. The replay and the overlay both use it."""
    ax, ay = tilt
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    return ry @ rx @ gravity_vector(tilt_deg)


class Replayer:
    """Replays one recording. `run([EngineParams, ...])` -> list of SimOut on the physics grid
    (nthread rollout threads per call; callable from several threads at once)."""

    def __init__(self, cfg: SceneConfig, rec: Recording, nthread: int = 2):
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
        self.t0 = float(rec.t_js[0])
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
        """Initial states of `base` as states of `base_x` (the internal slide at rest, appended)."""
        m, mx = self.base, self.base_x
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        d, dx = mujoco.MjData(m), mujoco.MjData(mx)
        out = np.zeros((len(states), mujoco.mj_stateSize(mx, spec)))
        for i, st in enumerate(states):
            mujoco.mj_setState(m, d, st, spec)
            dx.time = d.time
            dx.qpos[:m.nq], dx.qpos[m.nq:] = d.qpos, 0.0
            dx.qvel[:m.nv], dx.qvel[m.nv:] = d.qvel, 0.0
            mujoco.mj_getState(mx, dx, out[i], spec)
        return out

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

    def perturbed_states(self, n: int, sigma_q: float = 5e-5, seed: int = 0) -> np.ndarray:
        """(n, nstate) initial states within the uncertainty of the replay's initial state: the
        object position per axis by `sigma_pos0` (recording.initial_position_uncertainty), the hand
        joints by sigma_q (rad; an encoder-noise bound. In the benchmark's contact cases the floor
        is linear in the object perturbation, and the joints' own gives 1-3 % of it)."""
        rng = np.random.default_rng(seed)
        out = np.tile(self.state0, (n, 1))
        for i in range(n):
            out[i, 1 + self.idx.qpos_hand] += rng.normal(0, sigma_q, 16)
            if self.rec.has_object:
                a = 1 + self.idx.obj_qpos
                out[i, a:a + 3] += rng.normal(0, 1, 3) * self.sigma_pos0
        return out

    def run(self, params: list[EngineParams], state0: np.ndarray | None = None) -> list["SimOut"]:
        """state0: (1 or len(params), nstate) initial states of `base` (default: self.state0)."""
        models = [self.model_for(p) for p in params]
        delays = sorted({round(p.act_delay, 9) for p in params})
        ctrls = {d: self.control(d) for d in delays}
        init = self.state0[None] if state0 is None else np.asarray(state0)
        out: list[SimOut | None] = [None] * len(params)
        structured = [self.rec.has_object and needs_structure(p) for p in params]
        for group in (False, True):   # one rollout per model structure
            ids = [i for i in range(len(params)) if structured[i] == group]
            if not ids:
                continue
            g_init = init if len(init) == 1 else init[ids]
            warm = self.warmstart
            if group:
                g_init = self._to_structured(g_init)
                warm = np.concatenate([warm, np.zeros(self.base_x.nv - self.base.nv)])
            control = np.stack([ctrls[round(params[i].act_delay, 9)] for i in ids])
            state, _ = mujoco.rollout.rollout([models[i] for i in ids], self._scratch(group)[0], g_init, control,
                                              initial_warmstart=warm[None])
            m = models[ids[0]]
            nq, nv = m.nq, m.nv
            for k, i in enumerate(ids):
                s0 = g_init[0 if len(g_init) == 1 else k]   # the initial state is the sample at t0
                qpos = np.vstack([s0[1:1 + nq], state[k, :, 1:1 + nq]])
                qvel = np.vstack([s0[1 + nq:1 + nq + nv], state[k, :, 1 + nq:1 + nq + nv]])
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
