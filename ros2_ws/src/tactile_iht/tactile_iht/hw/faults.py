"""Fault schedules for the device emulators: "kind@t:arg" on their command lines."""
from __future__ import annotations

from typing import Sequence


def parse_fault(spec: str, known: Sequence[str], example: str = "stall@3:0.5") -> tuple[float, str, float]:
    """"kind@t:arg" -> (t s, kind, arg). Raises ValueError naming a malformed spec or an unknown kind."""
    try:
        kind, rest = spec.split("@", 1)
        t, _, arg = rest.partition(":")
        out = (float(t), kind, float(arg or 0.0))
    except ValueError:
        raise ValueError(f"bad fault spec {spec!r}; expected kind@t:arg, e.g. {example}") from None
    if kind not in known:
        raise ValueError(f"unknown fault {kind!r} in {spec!r}; known: {tuple(known)}")
    return out
