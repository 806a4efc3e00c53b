import pytest

from tactile_iht.hw.faults import parse_fault


def test_parse_fault_spec():
    assert parse_fault("stall@3:0.5", ("stall", "unplug")) == (3.0, "stall", 0.5)
    assert parse_fault("unplug@1.25", ("stall", "unplug")) == (1.25, "unplug", 0.0)


@pytest.mark.parametrize("spec,match", [("stall", "bad fault spec"), ("stall@x", "bad fault spec"),
                                        ("melt@1", "unknown fault 'melt'")])
def test_parse_fault_errors(spec, match):
    with pytest.raises(ValueError, match=match):
        parse_fault(spec, ("stall",))
