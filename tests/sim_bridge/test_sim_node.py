"""sim_node as a separate process: contract topics at their rates, commands applied by joint
name, the reset service, and clear errors for bad parameters."""
import subprocess
import time

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from iht_bringup.graph import NodeProc
from iht_bringup.graph_monitor import GraphMonitor
from iht_bringup.sim_graph import Supervisor
from tactile_iht import constants as C
from iht_ros.rosutil import COMMAND_QOS, SENSOR_QOS, joint_state_msg


def sim_proc(**overrides) -> NodeProc:
    return NodeProc("sim_node", "sim_bridge", "sim_node", [("sim_bridge", "sim_node.yaml")], overrides)


def run_to_exit(proc: NodeProc, timeout: float = 30.0) -> tuple[int, str]:
    r = subprocess.run(proc.command(), capture_output=True, text=True, timeout=timeout)
    return r.returncode, r.stdout + r.stderr


@pytest.fixture(scope="module")
def monitor():
    m = GraphMonitor("test_sim_node_monitor").start()
    yield m
    m.stop()


def test_topics_rates_commands_by_name_and_reset(tmp_path, monitor):
    sup = Supervisor([sim_proc()], tmp_path / "logs")
    sup.start()
    try:
        node = Node("test_sim_node_client", context=monitor.node.context)
        pub = node.create_publisher(JointState, C.TOPIC_JOINT_CMD, COMMAND_QOS)
        t_end = time.monotonic() + 20
        while monitor.count(C.TOPIC_RESKIN_TACTILE) < 20 and time.monotonic() < t_end:
            time.sleep(0.1)
            sup.check()
        w0 = time.monotonic()
        time.sleep(3.0)
        w1 = time.monotonic()
        for topic, hz in ((C.TOPIC_JOINT_STATES, 300), (C.TOPIC_RESKIN_TACTILE, 78), (C.TOPIC_OBJECT_POSE, 240),
                          (C.TOPIC_CLOCK, 300)):
            rate = monitor.rate(topic, w0, w1, clock="recv")
            assert abs(rate - hz) <= 0.05 * hz, f"{topic}: {rate:.1f} Hz, expected {hz} Hz"
        assert C.TOPIC_RESKIN_RAW not in monitor.recv  # tactile mode publishes signs only
        # A command with the names in reverse order: joint_3.0 (index distal) must be the one that moves.
        q_now = None
        sub_q = []
        node.create_subscription(JointState, C.TOPIC_JOINT_STATES, lambda m: sub_q.append(m), SENSOR_QOS)
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=monitor.node.context)
        ex.add_node(node)
        t_end = time.monotonic() + 5
        while not sub_q and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.1)
        from iht_ros.rosutil import joint_vector
        q_now = joint_vector(sub_q[-1])
        target = q_now.copy()
        target[3] = C.JOINT_LOWER[3] + 0.05   # open the index distal joint
        order = list(range(16))[::-1]
        msg = joint_state_msg(sub_q[-1].header.stamp, target[order], names=[C.JOINT_NAMES[i] for i in order])
        for _ in range(10):
            pub.publish(msg)
            ex.spin_once(timeout_sec=0.05)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        q_after = joint_vector(sub_q[-1])
        assert q_after[3] < q_now[3] - 0.3, (q_now[3], q_after[3])
        others = [i for i in range(16) if i != 3]
        assert np.max(np.abs(q_after[others] - q_now[others])) < 0.25
        # Reset: a new episode from the grasp; /clock keeps increasing.
        cli = node.create_client(Trigger, "/sim_node/reset")
        assert cli.wait_for_service(timeout_sec=5.0)
        fut = cli.call_async(Trigger.Request())
        t_end = time.monotonic() + 10
        while not fut.done() and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        assert fut.result().success, fut.result().message
        assert "episode 1" in fut.result().message
        time.sleep(0.5)
        clock = np.asarray(monitor.stamps[C.TOPIC_CLOCK])
        assert np.all(np.diff(clock) > 0)
        sup.check()
        ex.remove_node(node)
        node.destroy_node()
    finally:
        codes = sup.stop()
    assert codes == {"sim_node": 0}, (codes, (tmp_path / "logs" / "sim_node.log").read_text())


@pytest.mark.parametrize("overrides,expect", [
    ({"object": "teapot"}, "unknown object 'teapot'"),
    ({"objekt": "cylinder"}, "unknown parameter for sim_node: 'objekt' (did you mean 'object'?)"),
    ({"tactile_mode": "magnetic"}, "tactile_mode must be one of"),
    ({"tilt_deg": 80.0}, "tilt_deg must be in"),
])
def test_bad_parameters_exit_2_naming_the_problem(overrides, expect):
    code, out = run_to_exit(sim_proc(**overrides))
    assert code == 2, out
    assert expect in out, out
    assert "Traceback" not in out, out


def test_start_on_request_holds_time_at_zero_until_start(tmp_path):
    """start_on_request: only /clock at 0 and no samples (nothing to act on) until ~/start; then
    time runs from 0 and the samples flow."""
    mon = GraphMonitor("test_sim_hold_monitor", topics=(C.TOPIC_CLOCK, C.TOPIC_OBJECT_POSE, C.TOPIC_JOINT_STATES))
    mon.start()
    sup = Supervisor([sim_proc(start_on_request=True)], tmp_path / "logs")
    sup.start()
    try:
        t_end = time.monotonic() + 30
        while mon.count(C.TOPIC_CLOCK) < 20:   # held: /clock at 0, 20 Hz
            assert time.monotonic() < t_end, (tmp_path / "logs" / "sim_node.log").read_text()
            sup.check()
            time.sleep(0.1)
        time.sleep(0.5)
        assert set(mon.stamps[C.TOPIC_CLOCK]) == {0.0}
        assert mon.count(C.TOPIC_OBJECT_POSE) == 0 and mon.count(C.TOPIC_JOINT_STATES) == 0
        cli = mon.node.create_client(Trigger, "/sim_node/start")
        assert cli.wait_for_service(timeout_sec=10.0)
        fut = cli.call_async(Trigger.Request())   # answered through the monitor's executor thread
        t_end = time.monotonic() + 10
        while not fut.done():
            assert time.monotonic() < t_end
            time.sleep(0.05)
        assert fut.result().success and fut.result().message == "starting the simulation"
        t_end = time.monotonic() + 10
        while mon.count(C.TOPIC_OBJECT_POSE) < 50:
            assert time.monotonic() < t_end
            time.sleep(0.1)
        assert min(mon.stamps[C.TOPIC_OBJECT_POSE]) < 0.05   # from the start, nothing skipped
        mon.node.destroy_client(cli)
    finally:
        codes = sup.stop()
        mon.stop()
    assert codes == {"sim_node": 0}, codes
