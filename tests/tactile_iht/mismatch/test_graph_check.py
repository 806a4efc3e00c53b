"""graph_check's ambiguous alternatives: each one-parameter alternative the data could not name is
added to the fitted overlay at its estimate, and the graph replay's residuals pick one only when it
does twice as well as every other on the held-out recordings (hand-made rows)."""
from tactile_iht.mismatch.graph_check import alternative_overlays, preferred_alternative, section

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
