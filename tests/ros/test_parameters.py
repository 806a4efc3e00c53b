"""declare_config, the one path from ROS parameters to every node's config: a wrong type, a value
out of range and a name no field declares are each one ValueError naming the parameter (run_node
turns it into one ``[error]`` line and exit code 2), and an integer where a number is expected is
taken as that number, as a user writing ``-p flush_interval_s:=2`` means."""
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from iht_bringup.recorder_node import RecorderConfig  # noqa: E402
from reskin_driver.binarizer_node import BinarizerNodeConfig  # noqa: E402
from iht_ros.rosutil import declare_config  # noqa: E402


@pytest.fixture
def make_node():
    rclpy.init()
    nodes = []

    def make(**overrides):
        node = rclpy.create_node("param_test", parameter_overrides=[Parameter(k.replace("__", "."), value=v)
                                                                  for k, v in overrides.items()])
        nodes.append(node)
        return node

    yield make
    for n in nodes:
        n.destroy_node()
    rclpy.shutdown()


def test_defaults_and_integer_for_a_number(make_node):
    cfg = declare_config(make_node(flush_interval_s=2, queue_depth=7), RecorderConfig)
    assert cfg.flush_interval_s == 2.0 and isinstance(cfg.flush_interval_s, float)
    assert cfg.queue_depth == 7 and cfg.compression == "zstd"
    cfg = declare_config(make_node(binarizer__thresholds=[1, 2, 3]), BinarizerNodeConfig)
    assert cfg.binarizer.thresholds == [1.0, 2.0, 3.0] and all(isinstance(v, float) for v in cfg.binarizer.thresholds)


@pytest.mark.parametrize("overrides,expected", [
    ({"queue_depth": "many"}, "'queue_depth' must be an integer (default 1000; Subscription history depth"),
    ({"flush_interval_s": "1s"}, "'flush_interval_s' must be a number (default 1.0;"),
    ({"flush_interval_s": True}, "got true (a boolean)"),
    ({"binarizer__history": 2.5}, "'binarizer.history' must be an integer (default 50;"),
    ({"binarizer__axis_perm": [0.0, 1.0, 2.0]}, "'binarizer.axis_perm' must be a list of integers (default [0, 1, 2];"),
    ({"binarizer__thresholds": ["a", "b", "c"]}, "'binarizer.thresholds' must be a list of numbers"),
])
def test_wrong_type_names_parameter_type_and_default(make_node, overrides, expected):
    cls = BinarizerNodeConfig if any(k.startswith("binarizer") for k in overrides) else RecorderConfig
    with pytest.raises(ValueError) as e:
        declare_config(make_node(**overrides), cls)
    assert expected in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("overrides,expected", [
    ({"reset_gap_s": -1.0}, "reset_gap_s must be in (0, 60] s, got -1.0"),
    ({"realtime_priority": 120}, "realtime_priority must be 0..99"),
    ({"binarizer__alpha": 1.5}, "alpha must be in [0, 1), got 1.5"),
])
def test_value_out_of_range_names_the_range(make_node, overrides, expected):
    with pytest.raises(ValueError) as e:
        declare_config(make_node(**overrides), BinarizerNodeConfig)
    assert expected in str(e.value) and "param_test" in str(e.value)


def test_unknown_names_are_refused_with_the_closest_names(make_node):
    with pytest.raises(ValueError) as e:
        declare_config(make_node(history=30, reset_gapp_s=1.0, qos_overrides__x__y=1), BinarizerNodeConfig)
    msg = str(e.value)
    assert msg.startswith("unknown parameters for param_test: 'history' (did you mean 'binarizer.history'?), "
                          "'reset_gapp_s' (did you mean 'reset_gap_s'?); its parameters: "), msg
    assert "qos_overrides" not in msg.split(";")[0]
