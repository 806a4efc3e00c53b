"""Decisions that keep the selection from giving a confident wrong answer where the recordings
cannot separate two explanations (issue 7: "never a confident wrong answer").

Pure functions on fit summaries (analyze._summary dicts) and the excitation report, so they can
be tested on hand-made inputs:

- `delay_name`: actuation vs joint-sensor delay. A sensor delay shifts only the joint-state
  stream; an actuation delay shifts the physics, so the object pose and the tactile field move
  with it. The fitted actuation delay's effect on those independent streams decides; without
  them, or when it is within what the simulation cannot reproduce of itself, the name is
  reported as not separable (the value stays reliable).
- `pair_choice`: the joint test of a confusable pair; when neither effect adds to the other and
  both explain the data alone, the pair named in AMBIGUOUS_PAIRS is reported as ambiguous with
  both estimates instead of naming the one with the better BIC.
- `stand_ins`: in a recording whose object barely moves relative to the hand (object-side
  effects weakly excited), a whole-hand or contact effect (tilt, contact friction) that explains
  the data only partly is a stand-in for what cannot be tested: not named.
"""
from __future__ import annotations

from .recording import WEAK  # excitation_report prefix: fitted, but not trusted alone

DELAYS = ("actuation_delay", "sensor_delay")
INDEPENDENT = ("obj", "tac")          # streams a joint-sensor delay leaves untouched
DELAY_REL_MIN = 0.02                  # the independent streams must change by >= 2 % of their energy
AMBIGUOUS_PAIRS = (("tilt", "object_mass"), ("object_mass", "internal_mass"))
OBJECT_EFFECTS = ("object_mass", "com_offset", "internal_mass")
# Whole-hand or contact effects that an untestable object effect can look like. torque_scale: a
# heavier or off-centre object loads the fingers that hold it, which weaker PD gains mimic (the wide
# contact benchmark case with a 15 mm COM offset named torque_scale, tactile residual 94 % left).
STAND_INS = ("tilt", "contact_friction", "torque_scale")
NOT_SEPARABLE = "not_separable"


def delay_name(s_act: dict, floor_rss: dict) -> tuple[str, dict]:
    """(name, evidence) for a delay fitted as an actuation delay (summary `s_act`).

    evidence["change"] = held-out residual energy the actuation delay removes from the object
    pose and tactile groups (negative: it makes them worse); the threshold is the larger of the
    simulation's own non-reproducibility there (`floor_rss`, same units) and DELAY_REL_MIN of
    their energy. Removes more -> actuation_delay; adds more -> sensor_delay (the physics is on
    time, only the joint stream lags); else not separable."""
    b, a = s_act.get("held_groups_before", {}), s_act.get("held_groups_after", {})
    gs = [g for g in INDEPENDENT if g in b and g in a]
    if not gs:
        return NOT_SEPARABLE, {"groups": [], "change": 0.0, "threshold": 0.0,
                               "reason": "no object pose or tactile stream"}
    change = float(sum(b[g] - a[g] for g in gs))
    thr = float(max(sum(floor_rss.get(g, 0.0) for g in gs), DELAY_REL_MIN * sum(b[g] for g in gs)))
    ev = {"groups": gs, "change": change, "threshold": thr,
          "per_group": {g: float(b[g] - a[g]) for g in gs}}
    if change > thr:
        ev["reason"] = "shifting the physics also fits the object pose/tactile: the commands act late"
        return "actuation_delay", ev
    if change < -thr:
        ev["reason"] = "shifting the physics makes the object pose/tactile worse: only the joint stream lags"
        return "sensor_delay", ev
    ev["reason"] = ("the object pose/tactile change by less than the simulation reproduces of itself there: "
                    "they do not time the physics in this recording")
    return NOT_SEPARABLE, ev


def pair_choice(name: str, other: str, need_name: bool, need_other: bool, other_passes: bool = True) -> str:
    """Outcome of the joint fit of a confusable pair (`name` = the round's winner, `other` its
    partner; need_x: x adds to the other in the joint fit; other_passes: the partner passed the
    gates alone): "both", name, other, or "ambiguous" when neither adds to the other, both explain
    the data alone and the pair is one of AMBIGUOUS_PAIRS (otherwise the better BIC keeps it, as
    before)."""
    pair = (name, other) in AMBIGUOUS_PAIRS or (other, name) in AMBIGUOUS_PAIRS
    if need_name and need_other:
        return "both"
    if need_other and not need_name:
        # the partner replaces the winner only if it also stands alone; else the data disagree
        return other if other_passes else ("ambiguous" if pair else name)
    if need_name and not need_other:
        return name
    return "ambiguous" if (pair and other_passes) else name


def weak_object_effects(rep: dict) -> list[str]:
    """Object-side effects the excitation report marks as weakly excited (object present)."""
    return [e for e in OBJECT_EFFECTS if str(rep.get(e, "")).startswith(WEAK)]


def stand_ins(accepted: list[str], unexplained_groups: list[str], rep: dict) -> list[str]:
    """Accepted effects that are likely stand-ins for object-side effects this recording cannot
    test: only when the object barely moves (weak object excitation) and residual is left."""
    if not weak_object_effects(rep) or not unexplained_groups:
        return []
    return [n for n in accepted if n in STAND_INS]


def untestable_alternatives(alternatives: list[str], rep: dict) -> list[str]:
    """Weakly excited object effects to add to an ambiguity among stand-ins or object effects (the
    object barely moves, so the recording cannot rule them out either); [] when there are none."""
    weak = weak_object_effects(rep)
    if not any(a in STAND_INS + OBJECT_EFFECTS for a in alternatives):
        return []
    return [w for w in weak if w not in alternatives]
