"""A simulator overlay (YAML): engine, object and sensor parameters on top of a SceneConfig, for
the simulator and training. The mismatch tool writes one from the effects it accepts
(`mismatch.overlay.overlay_from_state`); a user can write one by hand.

Who calls it: `sim.world.World` (sim_node's `overlay` parameter) and `envs.IHTEnv`
(`EnvConfig.overlay`) build their model with `build_overlay_model(cfg, ov)`: `apply_overlay_spec`
before compiling (command delay via MuJoCo's actuator history, internal mass), `apply_overlay`
after (gains, friction, damping, gravity, object). Sensor-side effects (joint-state delay,
backlash, cross-talk, hysteresis, drift, saturation) are `SensorStream`, one sample at a time
(sim_node's published joint states and raw field), with the formulas of `sim.sensor_effects` (the mismatch tool's models use the same).
`load_overlay` validates a file against `SCHEMA`.
"""
from __future__ import annotations

from collections import deque
from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import yaml

from .. import constants as C
from .scene import SceneConfig, SceneIndex, build_model, set_body_inertial
from .sensor_effects import TAU0, backlash_offset, crosstalk_kernel

VERSION = 1


def save_overlay(ov: dict, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(ov, sort_keys=False))


# The schema: section -> keys. A key outside it is a typo and must not silently do nothing.
SCHEMA = {
    "engine": ("command_delay_s", "torque_scale", "frictionloss", "damping_add", "gravity", "tilt_rad"),
    "object": ("mass_scale", "com_offset", "pad_friction", "internal_mass"),
    "sensor": ("joint_state_delay_s", "backlash_rad", "backlash_switch_nm", "taxel_crosstalk", "hysteresis_t",
               "drift_t_per_s", "saturation_t"),
}
_PER_JOINT = ("torque_scale", "frictionloss", "damping_add", "backlash_rad")
_VECTORS = {"gravity": 3, "tilt_rad": 2, "com_offset": 3}
_POSITIVE = ("torque_scale", "mass_scale", "pad_friction", "saturation_t", "backlash_switch_nm")
_SIGNED = ("drift_t_per_s", "taxel_crosstalk")


def _number(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ValueError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def check_overlay(ov, source: str = "overlay") -> dict:
    """Validate an overlay dict against the schema (sections, keys, joint names, value types and
    signs). Returns it; raises ValueError naming `source` and the offending entry."""
    if not isinstance(ov, dict) or ov.get("mismatch_overlay") != VERSION:
        raise ValueError(f"{source}: not a mismatch overlay (expected key mismatch_overlay: {VERSION})")
    bad = sorted(set(ov) - set(SCHEMA) - {"mismatch_overlay"})
    if bad:
        raise ValueError(f"{source}: unknown section(s) {bad}; expected {sorted(SCHEMA)}")
    for sec, keys in SCHEMA.items():
        part = ov.get(sec) or {}
        if not isinstance(part, dict):
            raise ValueError(f"{source}: section {sec!r} must be a mapping, got {part!r}")
        bad = sorted(set(part) - set(keys))
        if bad:
            raise ValueError(f"{source}: unknown key(s) {bad} in section {sec!r}; expected {list(keys)}")
        for k, v in part.items():
            where = f"{source}: {sec}.{k}"
            if k in _PER_JOINT:
                if not isinstance(v, dict):
                    raise ValueError(f"{where} must map joint names to values, got {v!r}")
                unknown = [n for n in v if n not in C.JOINT_NAMES]
                if unknown:
                    raise ValueError(f"{where} names unknown joints {unknown}; expected names from {list(C.JOINT_NAMES)}")
                vals = {n: _number(x, f"{where}.{n}") for n, x in v.items()}
                if any((x <= 0) if k in _POSITIVE else (x < 0) for x in vals.values()):
                    raise ValueError(f"{where} must be {'> 0' if k in _POSITIVE else '>= 0'}, got {v}")
            elif k in _VECTORS:
                if not isinstance(v, (list, tuple)) or len(v) != _VECTORS[k]:
                    raise ValueError(f"{where} must be a list of {_VECTORS[k]} numbers, got {v!r}")
                [_number(x, where) for x in v]
            elif k == "internal_mass":
                if not isinstance(v, dict) or set(v) != {"mass_kg", "freq_hz"}:
                    raise ValueError(f"{where} must be {{mass_kg: ..., freq_hz: ...}}, got {v!r}")
                if min(_number(v["mass_kg"], where), _number(v["freq_hz"], where)) <= 0:
                    raise ValueError(f"{where} values must be > 0, got {v}")
            else:
                x = _number(v, where)
                if (x <= 0) if k in _POSITIVE else (x < 0 and k not in _SIGNED):
                    raise ValueError(f"{where} must be {'> 0' if k in _POSITIVE else '>= 0'}, got {v}")
    return ov


def load_overlay(path: str | Path) -> dict:
    """Read and validate an overlay YAML. ValueError naming the path: missing file, bad YAML,
    not an overlay, or an entry outside the schema."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"overlay file {str(path)!r} does not exist (or is not a file)")
    try:
        ov = yaml.safe_load(p.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as e:
        raise ValueError(f"overlay file {str(path)!r} is not valid YAML: {' '.join(str(e).split())}") from e
    return check_overlay(ov, f"overlay file {str(path)!r}")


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
    """Edit a compiled scene model (from sim.scene.build_model) in place. A COM offset needs an
    object compiled as non-simple (scene.set_body_inertial says so); build_overlay_model puts it in
    the spec instead."""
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
    if "mass_scale" in obj or "com_offset" in obj:
        b, s = idx.obj_body, float(obj.get("mass_scale", 1.0))
        set_body_inertial(model, b, mass=model.body_mass[b] * s, inertia=model.body_inertia[b] * s,
                          ipos=model.body_ipos[b] + np.asarray(obj["com_offset"]) if "com_offset" in obj else None)
    if "pad_friction" in obj:
        model.geom_priority[idx.pad_geom] = 1
        model.geom_friction[idx.pad_geom, 0] = obj["pad_friction"]


def build_overlay_model(cfg: SceneConfig, ov: dict) -> mujoco.MjModel:
    """`sim.scene.build_model(cfg)` with the overlay: spec-level parts before compiling (the COM
    offset added to the config's, so both compose and the compiled mass matrix knows it), the rest
    on the compiled model (after the config's own gains)."""
    obj = ov.get("object", {})
    if "com_offset" in obj and cfg.object != "none":
        cfg = replace(cfg, com_offset=tuple(np.asarray(cfg.com_offset, float) + np.asarray(obj["com_offset"], float)))
        ov = dict(ov, object={k: v for k, v in obj.items() if k != "com_offset"})
    model = build_model(cfg, edit_spec=lambda spec: apply_overlay_spec(spec, ov))
    apply_overlay(model, ov)
    return model


def _joint_vector(values: dict | None, default: float) -> np.ndarray | None:
    """{joint name: value} -> (16,) CAN order, `default` where a joint is not named; None if empty."""
    if not values:
        return None
    v = np.full(C.NUM_JOINTS, float(default))
    for n, x in values.items():
        v[C.JOINT_NAMES.index(n)] = float(x)
    return v


def torque_scale_vector(ov: dict) -> np.ndarray | None:
    """engine.torque_scale as (16,) CAN order (1 where a joint is not named); None without it.
    Whoever rewrites PD gains after apply_overlay (reset randomisation) multiplies by this."""
    return _joint_vector(ov.get("engine", {}).get("torque_scale"), 1.0)


def backlash_switch(ov: dict) -> float:
    """sensor.backlash_switch_nm: N*m over which the link changes side of the gap (default TAU0)."""
    return float(ov.get("sensor", {}).get("backlash_switch_nm", TAU0))


def backlash_vector(ov: dict) -> np.ndarray | None:
    """sensor.backlash_rad as (16,) CAN order, rad (0 where not named); None without it."""
    return _joint_vector(ov.get("sensor", {}).get("backlash_rad"), 0.0)


class SensorStream:
    """The overlay's sensor effects one sample at a time, for a simulator that publishes as it steps.

    joints(t, q, qd, tau): the joint state to publish stamped t = the backlash-corrected sample
    of time t - joint_state_delay_s, linearly interpolated between physics samples (the first
    sample before there is history). field(t, field): cross-talk, hysteresis (the play operator,
    state kept between calls), drift from the episode's first field sample, saturation. Backlash
    uses the applied joint torque in place of the replay's link torque. reset() at a new episode."""

    def __init__(self, ov: dict):
        self.s = ov.get("sensor", {}) or {}
        self.delay = float(self.s.get("joint_state_delay_s", 0.0))
        self.beta = backlash_vector(ov)
        self.beta_switch = backlash_switch(ov)
        self.kernel = crosstalk_kernel() if self.s.get("taxel_crosstalk") else None
        self.reset()

    def reset(self) -> None:
        self._hist: deque = deque()
        self._y = None
        self._t0 = None

    def joints(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray):
        """(q, qd, tau), each (16,): what the sensor reports at time t."""
        q = np.array(q, float)
        if self.beta is not None:
            q = q - backlash_offset(self.beta, tau, self.beta_switch)
        if self.delay <= 0:
            return q, np.array(qd, float), np.array(tau, float)
        h = self._hist
        h.append((float(t), q, np.array(qd, float), np.array(tau, float)))
        tq = t - self.delay
        while len(h) > 1 and h[1][0] <= tq:   # keep the newest sample at or before t - d
            h.popleft()
        a = h[0]
        if len(h) == 1 or tq <= a[0]:
            return a[1].copy(), a[2].copy(), a[3].copy()
        b = h[1]
        w = (tq - a[0]) / (b[0] - a[0])
        return tuple((1 - w) * x + w * y for x, y in zip(a[1:], b[1:]))

    def field(self, t: float, field: np.ndarray) -> np.ndarray:
        """(16, 3) tesla in, (16, 3) tesla out."""
        s, f = self.s, np.array(field, float)
        if self._t0 is None:
            self._t0 = float(t)
        if self.kernel is not None:
            f = f + s["taxel_crosstalk"] * (self.kernel @ f)
        if s.get("hysteresis_t"):
            hw = s["hysteresis_t"]
            f = f.copy() if self._y is None else np.clip(self._y, f - hw, f + hw)
            self._y = f
        if s.get("drift_t_per_s"):
            f = f + s["drift_t_per_s"] * (float(t) - self._t0)
        if s.get("saturation_t"):
            f = np.clip(f, -s["saturation_t"], s["saturation_t"])
        return f
