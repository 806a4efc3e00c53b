"""Vectorized in-hand translation environment on MuJoCo (Gymnasium-style, auto-reset).

    env = IHTEnv(EnvConfig(num_envs=64))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(action)   # action (N, 16) policy order, [-1, 1]

obs is a dict: "obs" (N, 99) actor obs, "priv" (N, 42) privileged vector (PRIV_LAYOUT), "proprio_hist"
(N, 30, 32), "tactile_hist" (N, 30, 48) (zeros when cfg.tactile is False), all raw (networks
normalize). One step = one 20 Hz control period = 15 physics steps of 1/300 s with the deployed PD
law inside each (position actuators; tactile_iht.pd). Targets integrate exactly as deployed
(PolicySpec.next_target), and the observation comes from the shared ObservationBuilder.

The task (docs/training.md, "Task"): each episode draws a goal *displacement* along the pad's x
axis from the object's start, capped so that the goal lies on the pad (EnvConfig.goal_max_x); the
actor sees it as goal minus start, (d, 0, 0), and the reward holds the object there (overshoot and
speed terms on top of the paper's).

Termination (a drop) and truncation (the 20 s limit) are separate. Envs that finish are reset
inside `step`; the observation they ended on is in info["final_obs"] (same dict, rows of the done
envs valid) for value bootstrapping, and info["episode"] holds their episode statistics.

The physics runs on CPU threads (EnvConfig.backend "cpu", the default) or on MuJoCo Warp
("warp": one device model, every env a world); everything else is the same code on the host.
"""
from __future__ import annotations

import numpy as np

from .. import constants as C
from ..pd import PDGains, apply_to_model
from ..policy.obs import ObservationBuilder
from ..policy.spec import DEFAULT_GOAL, PolicySpec
from ..sim.batch import BatchSim
from ..sim.objects import get_object
from ..sim.scene import SceneConfig, build_model, reset_data
from ..tactile.pointcloud import sample_object_cloud
from ..tactile.skin import SkinConfig, SkinModel
from ..transforms import mat_to_quat
from .config import Box, EnvConfig
from .grasps import GraspCache
from .rewards import finger_forces, reward_terms, total_reward

# The teacher's privileged vector, in order: (name, size). Positions are the object's centre of
# mass in the pad frame (the true COM of every object, test objects included); "shape" is the
# (radius, length) scale relative to the 0.02944 x 0.27 m training cylinder.
PRIV_LAYOUT = (("com_pos", 3), ("shape", 2), ("mass", 1), ("friction", 1), ("com_local", 3), ("end_1", 3),
               ("end_2", 3), ("finger_force", 4), ("quat", 4), ("angvel", 3), ("fingertips", 12),
               ("com_disp", 3))
PRIV_DIM = sum(k for _, k in PRIV_LAYOUT)
TRAIN_RADIUS, TRAIN_HALF_LENGTH = 0.02944, 0.135


def cylinders_to_capsules(model) -> None:
    """In place: every object cylinder geom becomes a capsule of the same radius and total length."""
    import mujoco
    body = model.body("object").id
    for g in np.flatnonzero(model.geom_bodyid == body):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER and model.geom_size[g, 1] > model.geom_size[g, 0]:
            model.geom_type[g] = mujoco.mjtGeom.mjGEOM_CAPSULE
            model.geom_size[g, 1] -= model.geom_size[g, 0]


class IHTEnv:
    def __init__(self, cfg: EnvConfig | None = None):
        self.cfg = cfg = cfg or EnvConfig()
        cfg.validate()
        n = self.n = cfg.num_envs
        self.rng = np.random.default_rng(cfg.seed)
        obj = self.obj = get_object(cfg.object)
        r = cfg.randomization
        rand_obj = r.enabled and cfg.object == "cylinder_train"
        self.cache = GraspCache.load(cfg.object, cfg.grasp_dir)
        nominal = np.array([obj.shapes[i % len(obj.shapes)] for i in range(n)], dtype=np.float64)   # (n, 2)
        jit = self.rng.uniform(-r.scale_jitter, r.scale_jitter, (n, 2)) if rand_obj else np.zeros((n, 2))
        self.scale = nominal + jit          # (n, 2) scene scales: radius, length
        mass = self.rng.uniform(*r.mass_range, n) if rand_obj else None
        com = self.rng.uniform(-r.com_range, r.com_range, (n, 3)) if rand_obj else np.zeros((n, 3))
        self.friction = self.rng.uniform(*r.friction_range, n) if r.enabled else np.ones(n)
        self.cache_idx = np.array([self.cache.nearest_shape(*s) for s in nominal])
        self.overlay = self._torque_scale = self._backlash = self._jhist = None
        build = build_model
        if cfg.overlay is not None:
            build = self._load_overlay(cfg.overlay)
        models = [build(SceneConfig(object=cfg.object, scale=float(self.scale[i, 0]),
                                    length_scale=float(self.scale[i, 1]),
                                    object_mass=float(mass[i]) if mass is not None else None,
                                    com_offset=tuple(com[i]), friction=float(self.friction[i]),
                                    tilt_deg=cfg.tilt_deg)) for i in range(n)]
        # Privileged mass and COM are read from the compiled models, so they are the truth for
        # every object (the test objects' COM sits off their origin) and include any overlay.
        ob = models[0].body("object").id
        self.mass = np.array([m.body_subtreemass[ob] for m in models])
        self.com = np.array([m.body_ipos[ob] for m in models])    # (n, 3) object frame, m
        self.shape = self.scale * np.array([obj.rest_height / TRAIN_RADIUS, obj.half_length / TRAIN_HALF_LENGTH])
        if cfg.capsules:
            for m in models:
                cylinders_to_capsules(m)
        if cfg.backend == "warp":
            from ..sim.warp_batch import WarpBatchSim
            self.sim = WarpBatchSim(models, seed=cfg.seed, device=cfg.warp_device or None)
        else:
            self.sim = BatchSim(models, nthread=cfg.nthread, seed=cfg.seed)
        self.length = 2 * obj.half_length * self.scale[:, 1]
        self.spec = PolicySpec(modality=cfg.modality, kind="teacher", priv_dim=PRIV_DIM,
                               long_history=cfg.long_history, long_stride=cfg.long_stride)
        self.builder = ObservationBuilder(self.spec, n)
        self.skin = None
        if cfg.tactile:
            clouds = [sample_object_cloud(m, cfg.n_points, seed=cfg.seed + i) for i, m in enumerate(models)]
            self.skin = SkinModel(np.stack([c.points for c in clouds]), np.array([c.area for c in clouds]),
                                  SkinConfig(modality=cfg.modality, threshold_noise=r.threshold_noise if r.enabled else 0.0,
                                             flip_prob=C.TACTILE_FLIP_FRACTION if r.enabled else 0.0),
                                  seed=cfg.seed)
        self.tactile = np.zeros((n, C.NUM_TAXELS, 3), np.float32)
        self.target = np.zeros((n, C.NUM_JOINTS))
        self.q_init = np.zeros((n, C.NUM_JOINTS))
        self.q_obs = np.zeros((n, C.NUM_JOINTS))
        self.joint_bias = np.zeros((n, C.NUM_JOINTS))
        self.action_bias = np.zeros((n, C.NUM_JOINTS))
        self.push = np.zeros((n, 3))
        self.goal = np.tile(np.asarray(DEFAULT_GOAL), (n, 1))   # absolute, pad frame (the reward's)
        self.goal_disp = np.full(n, DEFAULT_GOAL[0])            # along pad x from the start (the actor's)
        self.t = np.zeros(n, np.int64)
        self.start_x = np.zeros(n)
        self.start_com = np.zeros((n, 3))
        self.ep_return = np.zeros(n)
        self.ep_max_x = np.zeros(n)
        self.ep_max_speed = np.zeros(n)
        self.ep_reached = np.zeros(n, bool)
        self.ep_first_reach = np.full(n, -1, np.int64)
        self.obj_body = self.sim.idx.obj_body
        lo, hi = self.spec.limits()
        self.observation_space = {"obs": Box(-np.inf, np.inf, (n, self.spec.obs_dim)),
                                  "priv": Box(-np.inf, np.inf, (n, PRIV_DIM)),
                                  "proprio_hist": Box(-np.inf, np.inf, (n, self.spec.seq_len, 32)),
                                  "tactile_hist": Box(-1.0, 1.0, (n, self.spec.seq_len, 48))}
        self.action_space = Box(-1.0, 1.0, (n, C.NUM_JOINTS))

    # ------------------------------------------------------------------------------------------
    def _load_overlay(self, path: str):
        """Read the simulator overlay (sim.overlay); returns the model builder that applies it. Engine and object
        parts go into every model (object mass / COM also into the privileged vector and the push
        forces); torque_scale is kept to compose with the PD gains drawn at every reset;
        joint_state_delay_s and backlash_rad act on the observed joint angles. The taxel effects
        are on the raw field, which this env does not model (sim_node applies them)."""
        import warnings
        from ..sim.overlay import (backlash_switch, backlash_vector, build_overlay_model, load_overlay,
                                   torque_scale_vector)
        from ..sim.sensor_effects import backlash_offset
        self._backlash_offset = backlash_offset   # bound once: it runs every control step
        ov = self.overlay = load_overlay(path)
        self._torque_scale = torque_scale_vector(ov)
        self._backlash = backlash_vector(ov)
        self._backlash_switch = backlash_switch(ov)
        sensor = ov.get("sensor") or {}
        self._js_delay = float(sensor.get("joint_state_delay_s", 0.0))
        if self._backlash is not None or self._js_delay > 0:
            # control-step history of the sensed joint angles, newest first: (K, N, 16)
            self._jhist = np.zeros((int(self._js_delay // C.CONTROL_DT) + 2, self.n, C.NUM_JOINTS))
        ignored = sorted(k for k in sensor if k not in ("joint_state_delay_s", "backlash_rad", "backlash_switch_nm")
                         and sensor[k])
        if ignored:
            warnings.warn(f"IHTEnv: overlay {path}: sensor effects {ignored} act on the raw field, which the "
                          "training env does not model; ignored here (sim_node applies them)", stacklevel=3)
        return lambda scfg: build_overlay_model(scfg, ov)

    def _sense_joints(self, ids) -> None:
        """Overlay only: push the sensed joint angles (backlash applied) into the history; at a
        reset (ids given) the env's whole history becomes its start pose."""
        q = self.sim.q if ids is None else self.sim.q[ids]
        if self._backlash is not None:
            tau = self.sim.tau if ids is None else self.sim.tau[ids]
            q = q - self._backlash_offset(self._backlash, tau, self._backlash_switch)
        if ids is None:
            self._jhist[1:] = self._jhist[:-1].copy()
            self._jhist[0] = q
        else:
            self._jhist[:, ids] = q[None]

    def _sensed_q(self, ids) -> np.ndarray:
        """The joint angles the overlay's sensor reports now: the history at joint_state_delay_s,
        linearly interpolated between control steps."""
        k, w = divmod(self._js_delay / C.CONTROL_DT, 1.0)
        k = int(k)
        return (1.0 - w) * self._jhist[k][ids] + w * self._jhist[k + 1][ids]

    def _pad_frame(self):
        """Object origin position (N, 3), rotation (N, 3, 3) and velocities in the pad frame."""
        s = self.sim
        rt = np.swapaxes(s.pad_rot, 1, 2)
        pos = np.einsum("nij,nj->ni", rt, s.obj_pos - s.pad_pos)
        rot = rt @ s.obj_rot
        lin = np.einsum("nij,nj->ni", rt, s.obj_linvel)
        ang = np.einsum("nij,nj->ni", rt, s.obj_angvel)
        return pos, rot, lin, ang

    def _com_pad(self, pos: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """(N, 3) the object's centre of mass in the pad frame, from _pad_frame's pos and rot."""
        return pos + np.einsum("nij,nj->ni", rot, self.com)

    def _draw_goals(self, ids: np.ndarray, start_pos: np.ndarray, start_com: np.ndarray) -> None:
        """Goal displacement d ~ U(goal_range) along pad x, capped so that the centre of mass ends
        within goal_max_x (on the pad); never below goal_range's low end. start_pos (origin) and
        start_com: (k, 3) pad frame, m."""
        lo, hi = self.cfg.goal_range
        hi = np.clip(np.minimum(hi, self.cfg.goal_max_x - start_com[:, 0]), lo, None)
        d = self.rng.uniform(lo, hi)
        self.goal_disp[ids] = d
        self.goal[ids] = start_pos + d[:, None] * np.array([1.0, 0.0, 0.0])

    def _tactile_hook(self, ids: np.ndarray, rng: np.random.Generator) -> None:
        s = self.sim
        self.tactile[ids] = self.skin.observe(s.obj_pos[ids], s.obj_rot[ids], s.pad_pos[ids], s.pad_rot[ids],
                                              s.obj_linvel[ids], s.obj_angvel[ids], env_ids=ids, rng=rng)

    def _noisy_q(self, ids=None) -> np.ndarray:
        r = self.cfg.randomization
        ids = slice(None) if ids is None else ids
        q = self.sim.q[ids] if self._jhist is None else self._sensed_q(ids)
        if not r.enabled:
            return q.copy()
        return q + self.joint_bias[ids] + self.rng.normal(0, r.joint_noise_step, q.shape)

    def _reset_envs(self, ids: np.ndarray) -> None:
        r, n = self.cfg.randomization, len(ids)
        for i in ids:
            q, tgt, pos, quat = self.cache.sample(self.cache_idx[i], self.rng)
            m, d = self.sim.models[i], self.sim.datas[i]
            if r.enabled:
                gains = PDGains(kp=self.rng.uniform(*r.kp_range, 16).tolist(),
                                kd=self.rng.uniform(*r.kd_range, 16).tolist())
                if self._torque_scale is not None:   # the overlay's torque scale on the drawn gains
                    s = self._torque_scale
                    gains = PDGains(kp=np.asarray(gains.kp) * s, kd=np.asarray(gains.kd) * s,
                                    tau_max=np.asarray(gains.tau_max) * s)
                apply_to_model(m, gains, self.sim.idx.act_hand)
            reset_data(m, d, q, pos, quat)
            d.ctrl[self.sim.idx.act_hand] = tgt
            d.xfrc_applied[:] = 0.0
            self.target[i] = tgt
            self.sim.ctrl[i] = tgt
        self.sim.sync_from_host(ids)
        self.joint_bias[ids] = self.rng.normal(0, r.joint_noise_bias, (n, 16)) if r.enabled else 0.0
        self.action_bias[ids] = self.rng.normal(0, r.action_noise_bias, (n, 16)) if r.enabled else 0.0
        self.push[ids] = 0.0
        pos, rot, _, _ = self._pad_frame()
        self.start_x[ids] = pos[ids, 0]
        self.start_com[ids] = self._com_pad(pos, rot)[ids]
        self._draw_goals(ids, pos[ids], self.start_com[ids])
        self.q_init[ids] = self.sim.q[ids]
        if self._jhist is not None:
            self._sense_joints(ids)
        if self.skin is not None:
            self.skin.resample_noise(ids)
            self._tactile_hook(ids, self.rng)
        self.q_obs[ids] = self._noisy_q(ids)
        self.builder.reset(self.q_obs[ids], self.target[ids], self.tactile[ids], goal=self.goal_obs(ids), env_ids=ids)
        self.ep_max_x[ids] = 0.0
        self.ep_max_speed[ids] = 0.0
        self.t[ids] = 0
        self.ep_return[ids] = 0.0
        self.ep_reached[ids] = False
        self.ep_first_reach[ids] = -1

    def goal_obs(self, ids) -> np.ndarray:
        """(k, 3) the goal as the actor sees it: goal minus start, (d, 0, 0), pad frame, m."""
        g = np.zeros((len(ids), 3))
        g[:, 0] = self.goal_disp[ids]
        return g

    def _obs(self) -> dict:
        pos, rot, _, ang = self._pad_frame()
        s = self.sim
        rt = np.swapaxes(s.pad_rot, 1, 2)
        axis = rot[:, :, 2] * (self.obj.start_axis_sign)
        half = 0.5 * self.length[:, None] * axis
        tips = np.einsum("nij,nkj->nki", rt, s.tip_pos - s.pad_pos[:, None]).reshape(self.n, 12)
        quat = np.array([mat_to_quat(R) for R in rot])
        com = self._com_pad(pos, rot)
        priv = np.concatenate([com, self.shape, self.mass[:, None], self.friction[:, None], self.com,
                               pos - half, pos + half, finger_forces(s.tau), quat, ang, tips,
                               com - self.start_com], axis=1)
        return {"obs": self.builder.actor_obs(), "priv": priv.astype(np.float32),
                "proprio_hist": self.builder.proprio_history(), "tactile_hist": self.builder.tactile_history()}

    # ------------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None):
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self._reset_envs(np.arange(self.n))
        if self.cfg.stagger_start:
            self.t[:] = self.rng.integers(0, self.cfg.episode_steps, self.n)
        return self._obs(), {}

    def step(self, action: np.ndarray):
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.n, C.NUM_JOINTS):
            raise ValueError(f"action must have shape {(self.n, C.NUM_JOINTS)} (policy order), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("action contains non-finite values")
        r = self.cfg.randomization
        self.target = self.spec.next_target(self.target, self.spec.action_to_can(np.clip(a, -1, 1)))
        ctrl = self.target
        if r.enabled:
            ctrl = ctrl + self.action_bias + self.rng.normal(0, r.action_noise_step, ctrl.shape)
            # random pushes: two applications per control step (facts 1.5), held as their mean force
            decay = r.push_decay ** (C.SIM_DT / r.push_decay_interval)
            for _ in range(2):
                self.push *= decay
                new = self.rng.random(self.n) < r.push_prob
                self.push[new] = self.rng.normal(0, 1, (new.sum(), 3)) * self.mass[new, None] * r.push_scale
            self.sim.set_object_force(self.push * (2.0 / C.SUBSTEPS))
        ctrl = np.clip(ctrl, C.JOINT_LOWER, C.JOINT_UPPER)
        self.sim.step(ctrl, post_step=self._tactile_hook if self.skin is not None else None)
        self.t += 1
        if self._jhist is not None:
            self._sense_joints(None)
        self.q_obs = self._noisy_q()
        self.builder.push(self.q_obs, self.target, self.tactile)
        pos, rot, lin, _ = self._pad_frame()
        axis = rot[:, :, 2]
        c = self.cfg
        dropped = (pos[:, 2] < c.drop_z) | (np.abs(pos[:, 1]) > c.max_offaxis) | (np.abs(pos[:, 0]) > c.max_x)
        truncated = (self.t >= c.episode_steps) & ~dropped
        disp = pos[:, 0] - self.start_x
        terms = reward_terms(pos, axis, self.length, self.goal, self.sim.q, self.q_init, self.sim.qd, self.sim.tau,
                             dropped, c.reward, disp=disp, goal_disp=self.goal_disp, linvel=lin)
        reward = total_reward(terms, c.reward)
        self.ep_return += reward
        self.ep_max_x = np.maximum(self.ep_max_x, disp)
        self.ep_max_speed = np.maximum(self.ep_max_speed, np.linalg.norm(lin, axis=1))
        reached = terms["r_goal"] > 0
        self.ep_first_reach[reached & ~self.ep_reached] = self.t[reached & ~self.ep_reached]
        self.ep_reached |= reached
        obs = self._obs()
        info = {"terms": terms, "disp": disp, "goal_dist": np.sqrt(-terms["r_iht"]), "vel_x": lin[:, 0],
                "obj_pos": self.sim.obj_pos.copy()}   # world, before any reset
        done = dropped | truncated
        if done.any():
            ids = np.flatnonzero(done)
            info["final_obs"] = {k: v.copy() for k, v in obs.items()}
            info["episode"] = {"ids": ids, "return": self.ep_return[ids].copy(), "length": self.t[ids].copy(),
                               "dropped": dropped[ids].copy(), "disp": disp[ids].copy(),
                               "max_disp": self.ep_max_x[ids].copy(), "reached": self.ep_reached[ids].copy(),
                               "first_reach": self.ep_first_reach[ids].copy(),
                               "goal_dist": info["goal_dist"][ids].copy(),
                               "goal_disp": self.goal_disp[ids].copy(),
                               "overshoot": np.maximum(self.ep_max_x[ids] - self.goal_disp[ids], 0.0),
                               "max_speed": self.ep_max_speed[ids].copy()}
            self._reset_envs(ids)
            obs = self._obs()
        return obs, reward, dropped, truncated, info

    def close(self) -> None:
        self.sim.close()
