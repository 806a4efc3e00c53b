"""Objects: the training cylinder with the release's randomization ranges, and the paper's test set.

Every object is described in its own body frame with its long axis along local +z (the scene lays
that axis along the translation direction). Sizes are in metres, masses in kilograms.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Part:
    """One collision primitive of an object, in the object frame."""

    kind: str                     # "box" | "cylinder" | "capsule" | "sphere"
    size: tuple[float, ...]       # MuJoCo geom size (half-extents / radius, half-length)
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    mass: float = 0.0             # kg; parts share the object's mass in proportion to this
    rgba: tuple[float, float, float, float] = (0.8, 0.5, 0.2, 1.0)


@dataclass(frozen=True)
class InternalMass:
    """A mass that moves inside the object along its local z axis (water in a bottle)."""

    mass: float          # kg
    travel: float        # +- m of free travel along local z
    radius: float        # m, only for the visual
    damping: float = 0.05  # N*s/m, slosh damping


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    parts: tuple[Part, ...]
    mass: float                        # kg, total (shell + internal mass)
    half_length: float                 # m, along local z at scale 1 (the object's end points)
    rest_height: float                 # m, local-frame distance from the axis to the surface that rests on the pad
    internal: InternalMass | None = None
    description: str = ""
    shapes: tuple[tuple[float, float], ...] = ((1.0, 1.0),)  # nominal (radius, length) scales: the training grid for the train cylinder
    start_axis_sign: float = 1.0       # +1: local +z along world +y (the translation direction); -1: reversed
    start_shift: float = 0.0           # m along world y of the object origin from the pad centre (at scale 1)
    start_range: tuple[float, float] = (-0.065, 0.005)  # m: grasps start the object this far along the translation axis from its start pose


# Training shapes: radius and length scaled independently over the release's 0.70-1.20 range (the
# release scaled both together, so a 6.5 x 22.2 cm cylinder, radius scale 1.104 and length scale
# 0.822 of the 0.02944 x 0.27 m training cylinder, was outside training). The grid holds the test
# cylinder's shape at (1.10, 0.82); every env adds U(+-RandomizationConfig.scale_jitter) to both.
TRAIN_RADIUS_SCALES = (0.70, 0.80, 0.90, 1.00, 1.10, 1.20)
TRAIN_LENGTH_SCALES = (0.70, 0.82, 0.95, 1.08, 1.20)
TRAIN_SHAPES = tuple((r, l) for r in TRAIN_RADIUS_SCALES for l in TRAIN_LENGTH_SCALES)

_TRAIN_R, _TRAIN_HALF = 0.02944, 0.135

OBJECTS: dict[str, ObjectSpec] = {
    "cylinder_train": ObjectSpec(
        name="cylinder_train",
        parts=(Part("cylinder", (_TRAIN_R, _TRAIN_HALF), mass=1.0),),
        mass=0.2, half_length=_TRAIN_HALF, rest_height=_TRAIN_R, shapes=TRAIN_SHAPES,
        description="training cylinder: length 0.27 m, radius 0.02944 m at scale 1 (release); radius and length scaled independently, mass randomized"),
    "cylinder": ObjectSpec(
        name="cylinder",
        parts=(Part("cylinder", (0.0325, 0.111), mass=1.0, rgba=(0.2, 0.6, 0.9, 1)),),
        mass=0.108, half_length=0.111, rest_height=0.0325,
        description="paper's in-domain test cylinder: 6.5 cm x 22.2 cm, 108 g"),
    "hammer": ObjectSpec(
        name="hammer",
        parts=(
            # rectangular handle (0.30 m) lying on the palm, then the head across it at the +z end,
            # its underside flush with the handle's (local -y is down), so the hammer lies flat
            Part("box", (0.016, 0.0125, 0.15), pos=(0.0, 0.0, -0.035), mass=0.084, rgba=(0.6, 0.4, 0.2, 1)),
            Part("box", (0.10, 0.032, 0.035), pos=(0.0, 0.0195, 0.15), mass=0.200, rgba=(0.5, 0.5, 0.55, 1)),
        ),
        mass=0.284, half_length=0.185, rest_height=0.0125, start_axis_sign=-1.0, start_shift=0.053,
        start_range=(0.0, 0.03),
        description="hammer: 37 x 6.4 x 20 cm, 284 g, COM near the head-handle joint (9.5 cm from the origin "
                    "toward the head); it lies flat (head and handle undersides flush) with the handle on the pad, the head just past "
                    "the index-side palm edge against the thumb and the COM 0.5 cm inside the pad edge; the "
                    "grasp caches start it up to 3 cm further onto the pad"),
    "screwdriver": ObjectSpec(
        name="screwdriver",
        parts=(
            Part("box", (0.027, 0.019, 0.07), pos=(0.0, 0.0, -0.127), mass=0.130, rgba=(0.9, 0.8, 0.1, 1)),
            Part("cylinder", (0.005, 0.127), pos=(0.0, 0.0, 0.070), mass=0.050, rgba=(0.7, 0.7, 0.7, 1)),
        ),
        mass=0.180, half_length=0.197, rest_height=0.019, start_shift=0.072, start_range=(-0.02, 0.01),
        description="screwdriver: 3.8 x 5.4 x 39.4 cm, 180 g, thick handle on the pad, thin shaft above it"),
    "bottle": ObjectSpec(
        name="bottle",
        parts=(Part("cylinder", (0.0325, 0.10), mass=1.0, rgba=(0.7, 0.9, 1.0, 0.6)),),
        mass=0.252, half_length=0.10, rest_height=0.0325,
        internal=InternalMass(mass=0.191, travel=0.06, radius=0.03),
        description="water bottle: diameter 6.5 cm, 0.20 m long (assumed), 252 g of which 191 g water "
                    "that slides along the axis (variable COM)"),
}


def object_names() -> list[str]:
    return sorted(OBJECTS)


def get_object(name: str) -> ObjectSpec:
    """Look up an object by name; unknown names raise ValueError listing the allowed ones."""
    try:
        return OBJECTS[name]
    except KeyError:
        raise ValueError(f"unknown object {name!r}; allowed: {', '.join(object_names())}") from None


def part_area(part: Part, scale: float = 1.0) -> float:
    """Surface area (m^2) of one primitive at the given uniform scale."""
    s = part.size
    if part.kind == "box":
        a, b, c = (2 * x * scale for x in s[:3])
        return 2 * (a * b + b * c + a * c)
    if part.kind == "cylinder":
        r, h = s[0] * scale, 2 * s[1] * scale
        return 2 * np.pi * r * h + 2 * np.pi * r * r
    if part.kind == "capsule":
        r, h = s[0] * scale, 2 * s[1] * scale
        return 2 * np.pi * r * h + 4 * np.pi * r * r
    if part.kind == "sphere":
        return 4 * np.pi * (s[0] * scale) ** 2
    raise ValueError(f"unsupported part kind {part.kind!r}")
