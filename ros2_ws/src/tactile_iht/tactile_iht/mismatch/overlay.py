"""The accepted effects of a fit as a simulator overlay (`sim.overlay`: schema, loading, applying)."""
from __future__ import annotations

from .. import constants as C
from ..sim.overlay import VERSION
from .model import State
from .replay import tilted_gravity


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
        ov["engine"]["gravity"] = tilted_gravity(tilt_deg, e.tilt).tolist()
        ov["engine"]["tilt_rad"] = [float(x) for x in e.tilt]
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
        ov["sensor"]["backlash_switch_nm"] = float(s.backlash_tau)
    if "taxel_crosstalk" in accepted:
        ov["sensor"]["taxel_crosstalk"] = float(s.crosstalk)
    if "sensor_hysteresis" in accepted:
        ov["sensor"]["hysteresis_t"] = float(s.hysteresis)
    if "drift" in accepted:
        ov["sensor"]["drift_t_per_s"] = float(s.drift)
    if "saturation" in accepted:
        ov["sensor"]["saturation_t"] = float(1.0 / s.inv_saturation)
    return ov
