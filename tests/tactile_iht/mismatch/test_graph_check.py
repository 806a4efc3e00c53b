"""graph_check's ambiguous alternatives: each one-parameter alternative the data could not name is
added to the fitted overlay at its estimate, and the graph replay's residuals pick one only when it
does twice as well as every other on the held-out recordings (hand-made rows). Backward
elimination: the accepted effects the overlay carries are left out in turn and the one the graph
needs least is dropped while leaving it out does not raise the held-out residual (fake replays)."""
from tactile_iht.mismatch import graph_check
from tactile_iht.mismatch.graph_check import (alternative_overlays, carried, drop_effects, effect_keys, eliminate,
                                              preferred_alternative, section)

FITTED = {"mismatch_overlay": 1, "engine": {"frictionloss": {"ffj_base": 0.02}}, "object": {}, "sensor": {}}
AMBIGUOUS = [{"alternatives": ["actuation_delay", "sensor_delay"],
              "estimates": {"actuation_delay": {"d": 0.0300004}, "sensor_delay": {"d": 0.0300034}}}]


def test_each_alternative_is_the_fitted_overlay_plus_its_one_parameter():
    alts = alternative_overlays(FITTED, AMBIGUOUS)
    assert list(alts) == ["actuation_delay 30.0 ms", "sensor_delay 30.0 ms"]
    a, s = alts.values()
    assert a["engine"] == {"frictionloss": {"ffj_base": 0.02}, "command_delay_s": 0.0300004} and a["sensor"] == {}
    assert s["sensor"] == {"joint_state_delay_s": 0.0300034} and "command_delay_s" not in s["engine"]
    assert FITTED["engine"] == {"frictionloss": {"ffj_base": 0.02}}            # the fitted overlay is not changed
    # alternatives that are not one simulator parameter are not replayed
    assert alternative_overlays(FITTED, [{"alternatives": ["torque_scale", "backlash"],
                                          "estimates": {"torque_scale": {"s": 0.8}, "backlash": {"beta": 0.01}}}]) == {}


def row(role, alts):
    return {"recording": f"{role}/bag", "role": role, "before": {"q": 400.0, "obj": 12.0},
            "after": {"q": 400.0, "obj": 12.0}, "alternatives": {k: {"resid": v} for k, v in alts.items()}}


def test_the_graph_prefers_an_alternative_only_by_a_factor_of_two():
    # measured (2026-12-20, a 30 ms command delay concealed in sim_node): held-out q 3.46 / obj 1.97
    # with the actuation delay, q 4.42 / obj 11.68 with the sensor delay
    rows = [row("train", {"act": {"q": 0.17, "obj": 0.01}, "sen": {"q": 2.56, "obj": 12.18}}),
            row("held-out", {"act": {"q": 3.46, "obj": 1.97}, "sen": {"q": 4.42, "obj": 11.68}})]
    assert preferred_alternative(rows) == "act"
    assert "prefers **act**" in "\n".join(section(rows))
    close = [row("held-out", {"act": {"q": 3.0, "obj": 1.0}, "sen": {"q": 4.0, "obj": 1.2}})]   # 3.0 > 0.5 * 4.0
    assert preferred_alternative(close) is None
    assert "does not tell them apart" in "\n".join(section(close))
    assert preferred_alternative([row("held-out", {})]) is None


TWO = {"mismatch_overlay": 1, "engine": {"frictionloss": {"ffj_base": 0.02}, "torque_scale": {"ffj_base": 0.7},
                                         "damping_add": {"ffj_base": 0.01}}, "object": {}, "sensor": {}}


def test_an_effect_is_left_out_by_removing_its_overlay_entries():
    assert effect_keys("coulomb") == [("engine", "frictionloss")]
    assert effect_keys("backlash") == [("sensor", "backlash_rad"), ("sensor", "backlash_switch_nm")]
    assert effect_keys("encoder_offset") == []          # the robot's calibration error: not in any overlay
    assert carried(TWO, ["coulomb", "viscous", "torque_scale", "encoder_offset", "coulomb"]) == ["coulomb", "viscous", "torque_scale"]
    ov = drop_effects(TWO, ["torque_scale", "viscous"])
    assert ov["engine"] == {"frictionloss": {"ffj_base": 0.02}} and ov["sensor"] == {}
    assert TWO["engine"]["torque_scale"] == {"ffj_base": 0.7}                  # the fitted overlay is not changed


def fake_runner(table, calls):
    """run(overlay, label) for eliminate: the residual of each row from `table` ({frozenset of the
    effects left out: [per-row resid]}), keyed by what the overlay lacks of TWO."""
    def run(ov, label):
        gone = frozenset(e for e in ("coulomb", "viscous", "torque_scale") if effect_keys(e)[0][1] not in ov["engine"])
        assert gone == frozenset(label.split("+"))   # the label names what the overlay lacks
        calls.append(label)
        return table[gone]
    return run


def rows_with(after):
    return [{"recording": f"{role}/bag", "role": role, "before": {"q": 160.0, "obj": 60.0}, "after": a, "alternatives": {}}
            for role, a in zip(("train", "held-out"), after)]


def test_backward_elimination_drops_a_stand_in_and_keeps_what_the_graph_needs():
    # measured (2026-12-24, seeds 6/7, a concealed Coulomb 0.03 N*m): coulomb + viscous + torque_scale
    # accepted; held-out graph q 84.8x with all three, 85.7x without viscous, 15.2x without the
    # torque scale, 17.3x with coulomb alone
    F = frozenset
    table = {F({"coulomb"}): [{"q": 145.5, "obj": 35.1}, {"q": 144.0, "obj": 26.3}],
             F({"viscous"}): [{"q": 86.3, "obj": 8.7}, {"q": 85.7, "obj": 13.4}],
             F({"torque_scale"}): [{"q": 14.8, "obj": 1.3}, {"q": 15.2, "obj": 1.3}],
             F({"torque_scale", "coulomb"}): [{"q": 150.0, "obj": 40.0}, {"q": 151.0, "obj": 30.0}],
             F({"torque_scale", "viscous"}): [{"q": 16.5, "obj": 1.7}, {"q": 17.3, "obj": 2.0}]}
    rows, calls = rows_with([{"q": 85.4, "obj": 8.4}, {"q": 84.8, "obj": 13.2}]), []
    got = eliminate(rows, TWO, ["coulomb", "viscous", "torque_scale"], fake_runner(table, calls))
    assert calls == ["coulomb", "viscous", "torque_scale", "torque_scale+coulomb", "torque_scale+viscous"]
    assert got["dropped"] == ["torque_scale"]           # one-shot leave-one-out would also drop viscous (85.7 < 1.05 x 84.8)
    assert got["overlay"]["engine"] == {"frictionloss": {"ffj_base": 0.02}, "damping_add": {"ffj_base": 0.01}}
    assert got["effects"]["torque_scale"] == {"confirmed": False, "worst_with": 84.8, "worst_without": 15.2}
    assert got["effects"]["viscous"] == {"confirmed": True, "worst_with": 15.2, "worst_without": 17.3}   # 17.3 > 1.05 x 15.2
    assert got["effects"]["coulomb"]["confirmed"] and got["effects"]["coulomb"]["worst_without"] == 151.0
    assert rows[1]["confirmed"] == {"q": 15.2, "obj": 1.3} and rows[0]["without"]["torque_scale+viscous"]["resid"]["q"] == 16.5
    md = "\n".join(section(rows, got))
    assert "**torque_scale**: not confirmed on the graph (held-out worst group 15.20x without it, 84.80x with it)" in md
    assert "**viscous**: confirmed" in md and "`overlay_confirmed.yaml`" in md and "| 15.20 | 1.30 |" in md


def test_elimination_stops_when_every_effect_is_needed_and_skips_a_single_effect():
    F = frozenset
    table = {F({"coulomb"}): [{"q": 150.0}, {"q": 150.0}], F({"viscous"}): [{"q": 9.0}, {"q": 10.0 * graph_check.CONFIRM_RATIO + 0.01}],
             F({"torque_scale"}): [{"q": 40.0}, {"q": 40.0}]}
    rows, calls = rows_with([{"q": 9.0}, {"q": 10.0}]), []
    got = eliminate(rows, TWO, ["coulomb", "viscous", "torque_scale"], fake_runner(table, calls))
    assert calls == ["coulomb", "viscous", "torque_scale"] and got["dropped"] == [] and got["overlay"] is None
    assert all(c["confirmed"] for c in got["effects"].values()) and "confirmed" not in rows[1]
    # a rise within CONFIRM_RATIO is no confirmation: the effect is dropped
    table[F({"viscous"})][1] = {"q": 10.0 * graph_check.CONFIRM_RATIO}
    table[F({"viscous", "coulomb"})] = table[F({"viscous", "torque_scale"})] = [{"q": 200.0}, {"q": 200.0}]
    got = eliminate(rows_with([{"q": 9.0}, {"q": 10.0}]), TWO, ["coulomb", "viscous", "torque_scale"], fake_runner(table, []))
    assert got["dropped"] == ["viscous"]
    # one effect carried: nothing to eliminate (the "after" replay against "before" is that test)
    one = {"mismatch_overlay": 1, "engine": {"frictionloss": {"ffj_base": 0.02}}, "object": {}, "sensor": {}}
    got = eliminate(rows_with([{"q": 9.0}, {"q": 10.0}]), one, ["coulomb", "encoder_offset"], fake_runner({}, calls := []))
    assert calls == [] and got == {"effects": {}, "dropped": [], "steps": [], "overlay": None}


def test_the_last_effect_left_is_weighed_against_the_plain_simulator():
    F = frozenset
    ov = drop_effects(TWO, ["viscous"])
    table = {F({"coulomb", "viscous"}): [{"q": 150.0}, {"q": 150.0}], F({"torque_scale", "viscous"}): [{"q": 9.0}, {"q": 9.5}]}
    rows = rows_with([{"q": 85.0}, {"q": 84.8}])
    run = fake_runner(table, calls := [])
    got = eliminate(rows, ov, ["coulomb", "torque_scale"], lambda o, label: run(o, "+".join(sorted(label.split("+") + ["viscous"]))))
    assert got["dropped"] == ["torque_scale"] and len(calls) == 2
    # coulomb alone: without it is the rows' "before" (160x), with it 9.5x
    assert got["effects"]["coulomb"] == {"confirmed": True, "worst_with": 9.5, "worst_without": 160.0}
