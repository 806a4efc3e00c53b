"""Accepted effects as a configuration overlay (YAML) for the simulator and training.

Where to call it: `sim_node` and the training environments build their model with
`sim.scene.build_spec(cfg)` / `build_model(cfg)`; with an overlay they call
`apply_overlay_spec(spec, ov)` before compiling (command delay via MuJoCo's actuator history,
internal mass) and `apply_overlay(model, ov)` after (gains, friction, damping, gravity, object),
and pass their published joint states / raw tactile through `apply_sensor_overlay` (sensor-side
effects: joint-state delay, backlash, cross-talk, hysteresis, drift, saturation).
"""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import yaml

from .. import constants as C
from ..sim.scene import SceneIndex, gravity_vector
from .model import State, crosstalk_kernel, play

VERSION = 1


def overlay_from_state(st: State, accepted: list[str], tilt_deg: float = 0.0) -> dict:
    e, s = st.engine, st.sensor
    J = C.JOINT_NAMES
    ov: dict = {"mismatch_overlay": VERSION, "engine": {}, "object": {}, "sensor": {}}
    if "actuation_delay" in accepted:
        ov["engine"]["command_delay_s"] = float(e.act_delay)
    if "torque_scale" in accepted:
        ov["engine"]["torque_scale"] = {J[i]: float(v) for i, v in enumerate(e.torque_scale) if abs(v - 1) > 1e-3}
    if "coulomb" in accepted:
        ov["engine"]["frictionloss"] = {J[i]: float(v) for i, v in enumerate(e.coulomb) if v > 1e-4}
    if "viscous" in accepted:
        ov["engine"]["damping_add"] = {J[i]: float(v) for i, v in enumerate(e.viscous) if v > 1e-4}
    if "tilt" in accepted:
        ax, ay = e.tilt
        rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
        ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
        ov["engine"]["gravity"] = (ry @ rx @ gravity_vector(tilt_deg)).tolist()
        ov["engine"]["tilt_rad"] = [float(ax), float(ay)]
    if "object_mass" in accepted:
        ov["object"]["mass_scale"] = float(e.mass_scale)
    if "com_offset" in accepted:
        ov["object"]["com_offset"] = [float(x) for x in e.com_offset]
    if "contact_friction" in accepted:
        ov["object"]["pad_friction"] = float(e.pad_friction)
    if "internal_mass" in accepted:
        ov["object"]["internal_mass"] = {"mass_kg": float(e.internal_mass), "freq_hz": float(e.internal_freq)}
    if "sensor_delay" in accepted:
        ov["sensor"]["joint_state_delay_s"] = float(s.sensor_delay)
    if "backlash" in accepted:
        ov["sensor"]["backlash_rad"] = {J[i]: float(v) for i, v in enumerate(s.backlash) if v > 1e-5}
    if "taxel_crosstalk" in accepted:
        ov["sensor"]["taxel_crosstalk"] = float(s.crosstalk)
    if "sensor_hysteresis" in accepted:
        ov["sensor"]["hysteresis_t"] = float(s.hysteresis)
    if "drift" in accepted:
        ov["sensor"]["drift_t_per_s"] = float(s.drift)
    if "saturation" in accepted:
        ov["sensor"]["saturation_t"] = float(1.0 / s.inv_saturation)
    return ov


def save_overlay(ov: dict, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(ov, sort_keys=False))


def load_overlay(path: str | Path) -> dict:
    ov = yaml.safe_load(Path(path).read_text())
    if not isinstance(ov, dict) or ov.get("mismatch_overlay") != VERSION:
        raise ValueError(f"{path}: not a mismatch overlay (expected key mismatch_overlay: {VERSION})")
    return ov


def _joint_ids(model, names):
    bad = [n for n in names if n not in C.JOINT_NAMES]
    if bad:
        raise ValueError(f"overlay names unknown joints {bad}; expected names from {list(C.JOINT_NAMES)}")
    idx = SceneIndex.of(model)
    return {n: C.JOINT_NAMES.index(n) for n in names}, idx


def apply_overlay_spec(spec: mujoco.MjSpec, ov: dict) -> None:
    """Spec-level parts (before compile): command delay through the actuators' history buffer and
    a sprung internal mass in the object."""
    d = ov.get("engine", {}).get("command_delay_s")
    if d:
        for n in C.JOINT_NAMES:
            a = spec.actuator(n)
            a.nsample = int(np.ceil(d / spec.option.timestep)) + 3
            a.delay = float(d)
            a.interp = 1
    im = ov.get("object", {}).get("internal_mass")
    if im:
        m, f = float(im["mass_kg"]), float(im["freq_hz"])
        w = spec.body("object").add_body(name="overlay_internal")
        w.add_joint(name="overlay_slosh", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 0, 1], range=[-0.02, 0.02],
                    limited=mujoco.mjtLimited.mjLIMITED_TRUE, stiffness=m * (2 * np.pi * f) ** 2,
                    damping=2 * 0.1 * m * 2 * np.pi * f)
        w.add_geom(name="overlay_internal_g", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.004, 0, 0], mass=m,
                   contype=0, conaffinity=0)


def apply_overlay(model: mujoco.MjModel, ov: dict) -> None:
    """Edit a compiled scene model (from sim.scene.build_model) in place."""
    eng, obj = ov.get("engine", {}), ov.get("object", {})
    names = set(eng.get("torque_scale", {})) | set(eng.get("frictionloss", {})) | set(eng.get("damping_add", {}))
    ids, idx = _joint_ids(model, names)
    for n, s in eng.get("torque_scale", {}).items():
        a = idx.act_hand[ids[n]]
        model.actuator_gainprm[a, 0] *= s
        model.actuator_biasprm[a, 1:3] *= s
        model.actuator_forcerange[a] *= s
    for n, v in eng.get("frictionloss", {}).items():
        model.dof_frictionloss[idx.dof_hand[ids[n]]] = v
    for n, v in eng.get("damping_add", {}).items():
        model.dof_damping[idx.dof_hand[ids[n]]] += v
    if "gravity" in eng:
        model.opt.gravity[:] = eng["gravity"]
    if obj and idx.obj_body < 0:
        raise ValueError("overlay has object effects but the model has no object")
    if "mass_scale" in obj:
        model.body_mass[idx.obj_body] *= obj["mass_scale"]
        model.body_inertia[idx.obj_body] *= obj["mass_scale"]
    if "com_offset" in obj:
        model.body_sameframe[idx.obj_body] = 0   # else MuJoCo ignores the body_ipos edit
        model.body_simple[idx.obj_body] = 0
        model.body_ipos[idx.obj_body] += np.asarray(obj["com_offset"])
    if "pad_friction" in obj:
        model.geom_priority[idx.pad_geom] = 1
        model.geom_friction[idx.pad_geom, 0] = obj["pad_friction"]


def apply_sensor_overlay(ov: dict, t: np.ndarray, q: np.ndarray | None = None, tau: np.ndarray | None = None,
                         field: np.ndarray | None = None) -> dict:
    """Sensor-side effects on simulated streams: q (n, 16) rad with the applied torque tau (n, 16)
    for backlash; field (n, 16, 3) T. Returns {"t_js": stamps, "q": ..., "field": ...}."""
    s = ov.get("sensor", {})
    out = {"t_js": t + s.get("joint_state_delay_s", 0.0)}
    if q is not None:
        q = np.array(q, float)
        for n, beta in s.get("backlash_rad", {}).items():
            j = C.JOINT_NAMES.index(n)
            if tau is None:
                raise ValueError("backlash in the overlay needs the applied joint torque tau")
            q[:, j] -= beta * np.tanh(tau[:, j] / 0.005)
        out["q"] = q
    if field is not None:
        f = np.array(field, float)
        if s.get("taxel_crosstalk"):
            f = f + s["taxel_crosstalk"] * np.einsum("ki,tia->tka", crosstalk_kernel(), f)
        if s.get("hysteresis_t"):
            f = play(f.reshape(len(f), -1), s["hysteresis_t"]).reshape(f.shape)
        if s.get("drift_t_per_s"):
            f = f + s["drift_t_per_s"] * (t - t[0])[:, None, None]
        if s.get("saturation_t"):
            f = np.clip(f, -s["saturation_t"], s["saturation_t"])
        out["field"] = f
    return out
