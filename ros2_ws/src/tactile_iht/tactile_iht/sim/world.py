"""One simulated world as the hardware would deliver it: the ROS-free core of ``sim_node``.

A :class:`World` owns one MuJoCo scene (``sim.scene``) and advances it one physics step
(1/300 s, the joint PD running inside the step as position actuators) per :meth:`World.step`.
Each step reports which sensor streams are due, on the rates of the deployed hardware:

- joint state (q, qdot, actuator torque), every step: 300 Hz;
- tactile, when a 78 Hz sample boundary falls inside the step: the paper's skin model
  (``tactile.skin``) fed with the object's velocity finite-differenced over the interval since
  the previous tactile sample (what a 78 Hz sensor can know), thresholded to signs, or, in raw
  mode, a magnetometer-like field (``tactile.field_model``) from the same continuous signals;
- object pose, when a 240 Hz sample boundary falls inside the step (motion capture rate).

With `WorldConfig.overlay` (a mismatch overlay, docs/mismatch.md) the model carries its engine and
object effects, and the joint samples and raw field are what the overlay's sensor reports
(`sim.overlay.SensorStream`: backlash, joint-state delay, cross-talk, hysteresis, drift,
saturation); `joint_sample()` stays the true state.

Sample times lie on the physics grid, so the 78 Hz and 240 Hz streams have uneven spacing
(3 or 4 steps, 1 or 2 steps) with the exact mean rate; every sample carries its own sim time.
"""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .. import constants as C
from ..tactile.pointcloud import sample_object_cloud
from ..tactile.skin import SkinConfig, SkinModel, add_flip_noise, threshold
from ..transforms import angular_velocity
from .grasp import GraspResult, hold_command_history, undelayed_grasp
from .objects import get_object
from .scene import SceneConfig, SceneIndex, build_model, reset_data

TACTILE_MODES = ("tactile", "raw")
INITIAL_GRASPS = ("scripted", "none")
ACTUATIONS = ("position", "torque")
MOTOR_FORCE_LIMIT_NM = 5.0   # torque mode: the motors' own range (the driver's clamps are far inside it)


@dataclass
class WorldConfig:
    """What the simulated world is: object, tilt, sensor output and start state."""

    object: str = "cylinder"
    """Object name (tactile_iht.sim.objects: cylinder, cylinder_train, hammer, screwdriver, bottle)."""
    scale: float = 1.0
    """Uniform object scale in [0.5, 1.5]."""
    tilt_deg: float = 0.0
    """Hand tilt in degrees, [-45, 45]; positive puts the translation direction (world +y) uphill."""
    tactile_mode: str = "tactile"
    """'tactile': thresholded signs (/reskin/tactile); 'raw': magnetometer-like field (/reskin/raw)."""
    seed: int = 0
    """Seed of the skin model's threshold and flip noise and of the field model; episode k uses seed + k."""
    initial_grasp: str = "scripted"
    """'scripted': start from the scripted palm-up grasp (sim.grasp); 'none': home pose, object on the pad."""
    tactile_noise: bool = True
    """Apply the skin model's 3 % flip noise to the signs (tactile mode)."""
    field_noise: bool = True
    """Apply the field model's white noise (raw mode)."""
    n_points: int = 1000
    """Object surface points for the skin model."""
    friction: float = 1.0
    """Sliding friction of hand and object."""
    overlay: str | None = None
    """Path to a mismatch overlay YAML (tactile_iht.sim.overlay): engine and object effects in
    the model, sensor effects on the joint states and the raw field; None = the plain simulator."""
    actuation: str = "position"
    """'position': the joint PD runs inside each physics step (sim_node; `set_target`); 'torque':
    the 16 actuators are motors driven by `set_torque` (N*m) and the PD runs outside, in the
    driver (the wire-level world, hw.wire_world). The initial grasp uses the PD either way."""
    field_baseline: bool = False
    """Raw mode: the field includes each chip's baseline, as the board reports it (the ReSkin
    emulator); False: baseline removed, as /reskin/raw carries it (sim_node)."""

    def __post_init__(self) -> None:
        get_object(self.object)  # unknown names raise ValueError listing the allowed ones
        if self.tactile_mode not in TACTILE_MODES:
            raise ValueError(f"tactile_mode must be one of {TACTILE_MODES}, got {self.tactile_mode!r}")
        if self.initial_grasp not in INITIAL_GRASPS:
            raise ValueError(f"initial_grasp must be one of {INITIAL_GRASPS}, got {self.initial_grasp!r}")
        if self.actuation not in ACTUATIONS:
            raise ValueError(f"actuation must be one of {ACTUATIONS}, got {self.actuation!r}")
        if not (16 <= int(self.n_points) <= 20000):
            raise ValueError(f"n_points must be in [16, 20000], got {self.n_points}")
        self.scene_config().validate()
        if self.overlay is not None:
            from .overlay import load_overlay
            load_overlay(self.overlay)   # ValueError naming the file and the problem

    def scene_config(self) -> SceneConfig:
        return SceneConfig(object=self.object, scale=float(self.scale), tilt_deg=float(self.tilt_deg),
                           friction=float(self.friction))


@dataclass
class JointSample:
    """t: sim time (s); q, qd, tau: (16,) CAN order, rad, rad/s, N*m (actuator force)."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray


@dataclass
class TactileSample:
    """t: sim time (s); continuous: (16, 3) skin signals S (pad frame); signs: (16, 3) float32
    (sx, sy in {-1,0,1}, sz in {0,1}), always computed (the reference for raw mode); field:
    (16, 3) tesla in magnetometer axes and temperature (16,) deg C in raw mode, else None."""

    t: float
    continuous: np.ndarray
    signs: np.ndarray
    clean_signs: np.ndarray
    field: np.ndarray | None = None
    temperature: np.ndarray | None = None


@dataclass
class PoseSample:
    """t: sim time (s); pos (3,) m and quat (4,) wxyz of the object body in the world."""

    t: float
    pos: np.ndarray
    quat: np.ndarray


@dataclass
class Tick:
    """What one physics step produced. joints is always set; tactile / pose when due."""

    step: int
    joints: JointSample
    tactile: TactileSample | None = None
    pose: PoseSample | None = None


def make_skin(model: mujoco.MjModel, n_points: int, seed: int) -> SkinModel:
    """The world's skin model: n_points surface points of the object (seed), the s3_axis skin with
    its threshold noise. The mismatch tool builds its tactile model with this, not a copy."""
    cloud = sample_object_cloud(model, int(n_points), seed=seed)
    return SkinModel(cloud.points[None], np.array([cloud.area]), SkinConfig(modality="s3_axis"), seed=seed)


def reset_skin_noise(skin: SkinModel, episode_seed: int) -> None:
    """The episode's threshold (and flip) noise: episode k of a world with seed s uses s + k."""
    skin.rng = np.random.default_rng([int(episode_seed), 1])
    skin.resample_noise()


def _field_model():
    """The drivers' field model (raw mode), imported lazily so tactile mode never needs it."""
    from ..tactile.field_model import FieldModel, FieldModelConfig
    return FieldModel, FieldModelConfig


class World:
    """One MuJoCo world stepped at 1/300 s. Not thread-safe: one thread calls step/reset/set_target."""

    def __init__(self, cfg: WorldConfig | None = None) -> None:
        self.cfg = cfg or WorldConfig()
        self.overlay = self.sensor = None
        if self.cfg.overlay is not None:
            from .overlay import SensorStream, build_overlay_model, load_overlay
            self.overlay = load_overlay(self.cfg.overlay)
            self.model = build_overlay_model(self.cfg.scene_config(), self.overlay)
            self.sensor = SensorStream(self.overlay)
        else:
            self.model = build_model(self.cfg.scene_config())
        self.data = mujoco.MjData(self.model)
        self.idx = SceneIndex.of(self.model)
        self.dt = float(self.model.opt.timestep)
        a = self.idx.act_hand   # the PD actuator parameters, restored for the grasp in torque mode
        self._pd_params = (self.model.actuator_gainprm[a].copy(), self.model.actuator_biasprm[a].copy(),
                           self.model.actuator_forcerange[a].copy(), self.model.actuator_ctrllimited[a].copy())
        self.skin = make_skin(self.model, self.cfg.n_points, self.cfg.seed)
        self.field = None
        self._field_noise = None
        if self.cfg.tactile_mode == "raw":
            FieldModel, FieldModelConfig = _field_model()
            fcfg = FieldModelConfig() if self.cfg.field_noise else FieldModelConfig(noise_t=[0.0, 0.0, 0.0])
            self.field = FieldModel(fcfg, seed=self.cfg.seed)
        self.episode = -1
        self.grasp: GraspResult | None = None
        self.reset()

    # -------------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Sim time since the last reset, s (exact multiple of the physics step)."""
        return self.n_step * self.dt

    @property
    def target(self) -> np.ndarray:
        """Current joint targets (16,) rad, CAN order."""
        return self.data.ctrl[self.idx.act_hand].copy()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: the initial grasp (or home pose), fresh skin noise, time 0.
        seed: the noise seed for this episode (default cfg.seed + episode index)."""
        self.episode += 1
        s = self.cfg.seed + self.episode if seed is None else int(seed)
        self.rng = np.random.default_rng(s)
        reset_skin_noise(self.skin, s)
        if self.field is not None:
            self.field.reset(s)
        self._set_actuation("position")
        if self.cfg.initial_grasp == "scripted":
            self.grasp = undelayed_grasp(self.model, self.data)   # = scripted_grasp without an overlay's delay
        else:
            reset_data(self.model, self.data)
            self.grasp = None
        if self.cfg.actuation == "torque":
            self._set_actuation("torque")   # the grasp's state, now limp until set_torque
        self.data.time = 0.0
        hold_command_history(self.model, self.data)   # an overlay's command delay: the held target, up to t = 0
        self.n_step = 0
        if self.sensor is not None:   # the delayed joint stream starts from the state at t = 0
            self.sensor.reset()
            j = self.joint_sample()
            self.sensor.joints(0.0, j.q, j.qd, j.tau)
        self._last_tactile_t = 0.0
        b = self.idx.obj_body
        self._last_obj_pos = self.data.xpos[b].copy()
        self._last_obj_quat = self.data.xquat[b].copy()

    def _set_actuation(self, kind: str) -> None:
        """'position': the PD actuators of the scene (pd.actuator_params); 'torque': motors, force =
        ctrl in N*m (gain 1, no bias), zero torque until set_torque."""
        a, m = self.idx.act_hand, self.model
        gain, bias, frange, limited = self._pd_params
        if kind == "position":
            m.actuator_gainprm[a], m.actuator_biasprm[a] = gain, bias
            m.actuator_forcerange[a], m.actuator_ctrllimited[a] = frange, limited
        else:
            m.actuator_gainprm[a, 0] = 1.0
            m.actuator_biasprm[a, :3] = 0.0
            m.actuator_ctrllimited[a] = 0
            m.actuator_forcerange[a] = np.column_stack([np.full(C.NUM_JOINTS, -MOTOR_FORCE_LIMIT_NM),
                                                        np.full(C.NUM_JOINTS, MOTOR_FORCE_LIMIT_NM)])
            self.data.ctrl[a] = 0.0

    def set_torque(self, tau: np.ndarray) -> None:
        """Torque mode: joint torques (16,) N*m, CAN order, applied from the next step on."""
        if self.cfg.actuation != "torque":
            raise RuntimeError("set_torque needs WorldConfig.actuation='torque' (position mode runs its own PD)")
        tau = np.asarray(tau, dtype=np.float64)
        if tau.shape != (C.NUM_JOINTS,) or not np.all(np.isfinite(tau)):
            raise ValueError(f"joint torque must be {C.NUM_JOINTS} finite values, got {tau.tolist()}")
        self.data.ctrl[self.idx.act_hand] = tau

    def set_target(self, q_target: np.ndarray) -> None:
        """Joint position targets (16,) rad, CAN order; clipped to the joint limits (as the driver
        does). Non-finite targets raise ValueError and leave the previous targets in place."""
        if self.cfg.actuation != "position":
            raise RuntimeError("set_target needs WorldConfig.actuation='position' (torque mode: set_torque)")
        q = np.asarray(q_target, dtype=np.float64)
        if q.shape != (C.NUM_JOINTS,):
            raise ValueError(f"joint target must have shape ({C.NUM_JOINTS},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError(f"non-finite joint target {q.tolist()}")
        self.data.ctrl[self.idx.act_hand] = np.clip(q, C.JOINT_LOWER, C.JOINT_UPPER)

    # -------------------------------------------------------------------------------------------
    @staticmethod
    def _due(n: int, hz: float, dt: float) -> bool:
        """True if a sample boundary k/hz lies in ((n-1)*dt, n*dt] (integer arithmetic on the grid)."""
        per = 1.0 / (hz * dt)  # physics steps per sample, e.g. 300/78 = 3.846
        return int(np.floor(n / per + 1e-9)) > int(np.floor((n - 1) / per + 1e-9))

    def step(self) -> Tick:
        """One physics step (the PD inside it), then the samples that fall due."""
        mujoco.mj_step(self.model, self.data)
        self.n_step += 1
        n, t, d, ix = self.n_step, self.time, self.data, self.idx
        tick = Tick(step=n, joints=JointSample(t, d.qpos[ix.qpos_hand].copy(), d.qvel[ix.dof_hand].copy(),
                                               d.actuator_force[ix.act_hand].copy()))
        if self.sensor is not None:   # the overlay's joint sensor: backlash, delay
            j = tick.joints
            j.q, j.qd, j.tau = self.sensor.joints(t, j.q, j.qd, j.tau)
        due_tac, due_pose = self._due(n, C.RESKIN_HZ, self.dt), self._due(n, C.MOCAP_HZ, self.dt)
        if due_tac or due_pose:   # mj_step leaves the body poses of t - dt: the samples are of t
            mujoco.mj_kinematics(self.model, self.data)
        if due_tac:
            tick.tactile = self.sense(t)
            if self.sensor is not None and tick.tactile.field is not None:
                tick.tactile.field = self.sensor.field(t, tick.tactile.field)
        if due_pose:
            b = ix.obj_body
            tick.pose = PoseSample(t, d.xpos[b].copy(), d.xquat[b].copy())
        return tick

    def sense(self, t: float) -> TactileSample:
        """A tactile sample now, with the object's velocity finite-differenced since the previous one."""
        d, b = self.data, self.idx.obj_body
        pos, quat = d.xpos[b].copy(), d.xquat[b].copy()
        h = max(t - self._last_tactile_t, self.dt)
        lin = (pos - self._last_obj_pos) / h
        ang = angular_velocity(self._last_obj_quat, quat, h)
        self._last_tactile_t, self._last_obj_pos, self._last_obj_quat = t, pos, quat
        args = (pos[None], d.xmat[b].reshape(1, 3, 3), d.xpos[self.idx.pad_body][None],
                d.xmat[self.idx.pad_body].reshape(1, 3, 3), lin[None], ang[None])
        cont = self.skin.continuous(*args)[0]
        clean = threshold(cont, self.skin.cfg.eps)
        sample = TactileSample(t, cont, clean, clean)
        if self.field is not None:
            sample.field, sample.temperature = self.field.sample(cont.astype(np.float64),
                                                                 with_baseline=self.cfg.field_baseline)
        elif self.cfg.tactile_noise:
            sample.signs = add_flip_noise(clean, "s3_axis", self.skin.cfg.flip_prob, self.skin.rng)
        return sample

    def object_pose(self) -> PoseSample:
        b = self.idx.obj_body
        return PoseSample(self.time, self.data.xpos[b].copy(), self.data.xquat[b].copy())

    def joint_sample(self) -> JointSample:
        d, ix = self.data, self.idx
        return JointSample(self.time, d.qpos[ix.qpos_hand].copy(), d.qvel[ix.dof_hand].copy(),
                           d.actuator_force[ix.act_hand].copy())
