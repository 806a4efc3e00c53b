"""The candidate-effect library: named, parameterised models with their no-effect value, bounds,
what they need in the recording, and the physical statement each stands for.

Each effect writes its parameter vector theta into a model State (replay.EngineParams for engine
effects that need a new rollout, model.SensorParams for post-rollout sensor models)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .model import State


@dataclass(frozen=True)
class Effect:
    name: str
    kind: str                 # "engine" (needs rollouts) | "sensor" (post-rollout)
    params: tuple[str, ...]   # parameter names (per-joint effects: 16, joint_0.0 .. joint_15.0)
    unit: str | tuple[str, ...]   # one for every parameter, or one per parameter
    null: float               # no-effect value of every parameter
    lo: float
    hi: float
    step: float               # finite-difference / typical scale
    needs: tuple[str, ...]    # recording streams: "object", "tactile"
    set: Callable[[State, np.ndarray], None]
    meaning: str
    per_joint: bool = False
    # a per-joint engine effect is first screened with one value for all joints (analyze); False: the
    # tied fit only starts the per-joint one, which always runs (an encoder offset has no common sign:
    # the tied fit of -0.1 rad on the flexion joints stayed at 0, and the per-joint fit, which finds
    # it from there, never ran; from 0 instead of the tied 0.05 the per-joint fit of +0.05 stopped)
    screen: bool = True

    @property
    def k(self) -> int:
        return len(self.params)

    def unit_of(self, param: str) -> str:
        """The unit of one parameter (internal_mass: m in kg, f in Hz)."""
        if isinstance(self.unit, str):
            return self.unit
        return self.unit[self.params.index(param)]


def _pj(name):
    return tuple(f"{name}[joint_{i}.0]" for i in range(16))


def _set(attr, sensor=False, idx=None, transform=None):
    def f(st: State, th: np.ndarray) -> None:
        obj = st.sensor if sensor else st.engine
        v = transform(th) if transform else th
        if idx is None:
            setattr(obj, attr, float(v[0]) if np.ndim(getattr(obj, attr)) == 0 else np.array(v, float))
        else:
            arr = np.array(getattr(obj, attr), float)
            arr[idx] = v
            setattr(obj, attr, arr)
    return f


def _internal(st: State, th: np.ndarray) -> None:
    st.engine.internal_mass = float(th[0])
    st.engine.internal_freq = float(th[1])


LIBRARY: tuple[Effect, ...] = (
    Effect("actuation_delay", "engine", ("d",), "s", 0.0, 0.0, 0.12, 0.005, (), _set("act_delay"),
           "commands reach the joints late (transport/bus latency): every physical stream lags the commands"),
    Effect("sensor_delay", "sensor", ("d",), "s", 0.0, -0.02, 0.12, 0.003, (), _set("sensor_delay", True),
           "joint states are stamped late relative to the other streams"),
    Effect("torque_scale", "engine", _pj("s"), "-", 1.0, 0.3, 3.0, 0.05, (), _set("torque_scale"),
           "the motor produces a different torque than the PD commands (torque constant / PD gain mismatch)", True),
    Effect("coulomb", "engine", _pj("Fc"), "N*m", 0.0, 0.0, 0.3, 0.01, (), _set("coulomb"),
           "dry (Coulomb) joint friction: a torque opposing motion of constant size", True),
    Effect("viscous", "engine", _pj("b"), "N*m*s/rad", 0.0, 0.0, 0.5, 0.01, (), _set("viscous"),
           "viscous joint friction: a torque opposing motion proportional to speed", True),
    Effect("backlash", "sensor", _pj("beta"), "rad", 0.0, 0.0, 0.1, 0.002, (), _set("backlash", True),
           "free play between motor and link: the link sits beta behind the side the motor pushes", True),
    Effect("encoder_offset", "engine", _pj("o"), "rad", 0.0, -0.2, 0.2, 0.005, (), _set("encoder_offset"),
           "a joint encoder's zero is off (calibration error): the hand reads q + o and its PD servos that reading, "
           "so the link sits o short of where the joint state says", True, False),
    Effect("tilt", "engine", ("about_x", "about_y"), "rad", 0.0, -0.6, 0.6, 0.02, (), _set("tilt"),
           "the hand is tilted: gravity comes from another direction"),
    Effect("object_mass", "engine", ("scale",), "-", 1.0, 0.2, 5.0, 0.1, ("object",), _set("mass_scale"),
           "the object is heavier or lighter than modelled"),
    Effect("com_offset", "engine", ("x", "y", "z"), "m", 0.0, -0.03, 0.03, 0.003, ("object",), _set("com_offset"),
           "the object's centre of mass is off its geometric centre"),
    Effect("internal_mass", "engine", ("m", "f"), ("kg", "Hz"), 0.0, 0.0, 20.0, 0.01, ("object",), _internal,
           "a mass moves inside the object on a sprung mode (sloshing)"),
    Effect("contact_friction", "engine", ("mu",), "-", 1.0, 0.05, 3.0, 0.05, ("object",), _set("pad_friction"),
           "the object-palm contact has another friction (e.g. a plastic sheet on the pad)"),
    Effect("taxel_crosstalk", "sensor", ("c",), "-", 0.0, -0.5, 1.5, 0.02, ("tactile",), _set("crosstalk", True),
           "each taxel also reads a fraction of its neighbours' field"),
    Effect("sensor_hysteresis", "sensor", ("h",), "T", 0.0, 0.0, 2e-5, 2e-7, ("tactile",), _set("hysteresis", True),
           "the skin's reading lags reversals of loading by a fixed band (elastomer hysteresis)"),
    Effect("drift", "sensor", ("rate",), "T/s", 0.0, -1e-5, 1e-5, 2e-9, ("tactile",), _set("drift", True),
           "the field baseline drifts slowly (temperature)"),
    Effect("saturation", "sensor", ("inv_L",), "1/T", 0.0, 0.0, 1e6, 2e3, ("tactile",), _set("inv_saturation", True),
           "the magnetometer clips at |B| = L"),
)
BY_NAME = {e.name: e for e in LIBRARY}
# Confusable pairs tested jointly (facts 3.4). Object mass / internal mass: a sprung mass that
# barely moves inside the object is extra object mass (a 30 g, 4 Hz internal mass was once named
# object_mass x1.09 with the internal-mass fit at 1 % less BIC).
CONFUSABLE = (("actuation_delay", "viscous"), ("actuation_delay", "sensor_delay"), ("coulomb", "backlash"),
              ("object_mass", "internal_mass"), ("tilt", "object_mass"), ("coulomb", "viscous"), ("torque_scale", "backlash"), ("tilt", "backlash"),
              ("tilt", "torque_scale"), ("viscous", "torque_scale"),
              ("tilt", "encoder_offset"))

# bounds of the internal-mass parameters differ per parameter
PARAM_BOUNDS = {"internal_mass": (np.array([0.0, 0.5]), np.array([0.2, 20.0]), np.array([0.01, 0.5]), np.array([0.0, 3.0]))}


def bounds(e: Effect) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lo, hi, step, null) arrays of length e.k."""
    if e.name in PARAM_BOUNDS:
        return PARAM_BOUNDS[e.name]
    k = e.k
    return np.full(k, e.lo), np.full(k, e.hi), np.full(k, e.step), np.full(k, e.null)


def available(e: Effect, has_object: bool, has_tactile: bool) -> bool:
    return ("object" not in e.needs or has_object) and ("tactile" not in e.needs or has_tactile)


def tied(e: Effect) -> Effect:
    """A per-joint effect with one value shared by every joint: the cheap screening fit."""
    from dataclasses import replace
    return replace(e, params=(f"{e.params[0].split('[')[0]}[all joints]",), per_joint=False,
                   set=lambda st, th, e=e: e.set(st, np.full(16, float(th[0]))))
