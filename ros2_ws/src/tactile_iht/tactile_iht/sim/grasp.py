"""A scripted palm-up grasp: the object is laid on the pad, the fingers ramp from an open pose to a
curl over it, then squeeze moderately and settle. The training engineer's grasp generation
perturbs and filters these; the demo and the benchmarks use it directly."""
from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from .. import constants as C
from .scene import SceneIndex, reset_data

OPEN_POSE = np.array([0.0, 0.3, 0.3, 0.3] * 3 + [1.3, 0.1, 0.0, 0.0])
CURL_POSE = np.array([0.0, 1.25, 1.45, 1.2] * 3 + [1.3, 0.15, 0.45, 0.45])
SQUEEZE = 0.12      # rad: the final target sits at most this far beyond the settled pose


@dataclass
class GraspResult:
    hand_q: np.ndarray      # (16,) settled joint positions, CAN order
    target: np.ndarray      # (16,) the held joint targets
    obj_pos: np.ndarray     # (3,)
    obj_quat: np.ndarray    # (4,) wxyz
    drift: float            # m the object moved during the final settle
    touching: tuple[str, ...]  # bodies in contact with the object


def delayed_hand_actuators(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the hand's actuators with a command delay (a mismatch overlay's `command_delay_s`)."""
    act = SceneIndex.of(model).act_hand
    return act[model.actuator_delay[act] > 0]


def undelayed_grasp(model: mujoco.MjModel, data: mujoco.MjData, **kw) -> GraspResult:
    """`scripted_grasp` with the hand's command delay (if any) off during the grasp. The grasp is
    the simulator's set-up of a hand at rest, not part of the episode whose commands the delay acts
    on: a delayed world starts in the state of an undelayed one (with a 30 ms delay the grasp
    itself settled 2.3 mrad away, and a recording no longer started where the simulator starts,
    which mismatch.replay recognises). Call `hold_command_history` once the episode's clock is set."""
    ids = delayed_hand_actuators(model)
    saved = model.actuator_delay[ids].copy()
    model.actuator_delay[ids] = 0.0
    try:
        return scripted_grasp(model, data, **kw)
    finally:
        model.actuator_delay[ids] = saved


def hold_command_history(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    """Fill every delayed hand actuator's command history with its present control, stamped one
    physics step apart up to the step before `data.time`: the target has been held for longer than
    the delay, and a command set now arrives exactly the delay later. Needed
    after the clock is reset (World.reset sets time 0 after the grasp): a history stamped at the
    grasp's end (about 2.2 s) lies in the future of the episode's clock, and the delayed world then
    followed its first commands after one step, not after the delay."""
    dt = model.opt.timestep
    for a in delayed_hand_actuators(model):
        n = int(model.actuator_history[a][0])
        times = data.time - dt * np.arange(n, 0, -1, dtype=float)   # the steps before this one
        mujoco.mj_initCtrlHistory(model, data, int(a), times, np.full((n, 1), data.ctrl[a]))


def object_contacts(model: mujoco.MjModel, data: mujoco.MjData, idx: SceneIndex | None = None) -> tuple[str, ...]:
    """Names of bodies touching the object."""
    idx = idx or SceneIndex.of(model)
    names = set()
    for c in data.contact[: data.ncon]:
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if idx.obj_body in (b1, b2):
            names.add(model.body(b2 if b1 == idx.obj_body else b1).name)
    return tuple(sorted(names))


def scripted_grasp(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator | None = None,
                   joint_noise: float = 0.0, obj_offset: tuple[float, float] = (-0.01, 0.0),
                   ramp_s: float = 0.3, close_s: float = 1.2, settle_s: float = 1.0) -> GraspResult:
    """Run the grasp in `data` (mutated) and return the settled state.

    joint_noise: U(+-) rad added to the open and curl poses; obj_offset: (x, y) m from the pad centre."""
    idx = SceneIndex.of(model)
    rng = rng or np.random.default_rng(0)
    noise = lambda: rng.uniform(-joint_noise, joint_noise, C.NUM_JOINTS) if joint_noise > 0 else 0.0
    open_q = np.clip(OPEN_POSE + noise(), C.JOINT_LOWER, C.JOINT_UPPER)
    curl = np.clip(CURL_POSE + noise(), C.JOINT_LOWER, C.JOINT_UPPER)
    obj_pos = obj_quat = None
    if idx.obj_body >= 0:  # the compiled start pose (resting on the pad), shifted by obj_offset
        obj_pos = model.qpos0[idx.obj_qpos:idx.obj_qpos + 3] + np.array([obj_offset[0], obj_offset[1], 0.0])
        obj_quat = model.qpos0[idx.obj_qpos + 3:idx.obj_qpos + 7].copy()
    reset_data(model, data, open_q, obj_pos=obj_pos, obj_quat=obj_quat)
    dt = model.opt.timestep
    act = idx.act_hand
    for t in range(int(round(close_s / dt))):
        a = min(1.0, t * dt / ramp_s)
        data.ctrl[act] = open_q + (curl - open_q) * a
        mujoco.mj_step(model, data)
    q = data.qpos[idx.qpos_hand].copy()
    target = np.clip(q + np.clip(curl - q, -SQUEEZE, SQUEEZE), C.JOINT_LOWER, C.JOINT_UPPER)
    data.ctrl[act] = target
    p0 = data.xpos[idx.obj_body].copy() if idx.obj_body >= 0 else np.zeros(3)
    for _ in range(int(round(settle_s / dt))):
        mujoco.mj_step(model, data)
    p1 = data.xpos[idx.obj_body].copy() if idx.obj_body >= 0 else np.zeros(3)
    return GraspResult(hand_q=data.qpos[idx.qpos_hand].copy(), target=target,
                       obj_pos=p1, obj_quat=data.xquat[idx.obj_body].copy() if idx.obj_body >= 0 else np.array([1.0, 0, 0, 0]),
                       drift=float(np.linalg.norm(p1 - p0)), touching=object_contacts(model, data, idx))
