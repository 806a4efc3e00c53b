"""policy_node: the start-up ramp, checkpoint checks (missing, corrupt, mismatched spec), and the
node as a separate process against a fake hand (ramp -> run, stale-input hold and resume,
non-finite output hold, wrong joint names)."""
import subprocess
import threading
import time

import numpy as np
import pytest
import rclpy
import torch
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2

from iht_bringup.graph import NodeProc
from iht_bringup.graph_monitor import GraphMonitor
from iht_bringup.sim_graph import Supervisor
from tactile_iht import constants as C
from tactile_iht.policy import make_test_checkpoint
from iht_ros.rosutil import SENSOR_QOS, joint_state_msg, tactile_cloud
from translation_policy.policy_node import PolicyNodeConfig, load_runtime
from translation_policy.ramp import Ramp, default_checkpoint_path

Q0 = np.clip(C.HOME_POSE + 0.2, C.JOINT_LOWER, C.JOINT_UPPER)   # the "measured" pose of the fake hand


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return make_test_checkpoint(tmp_path_factory.mktemp("ck") / "test_s3.pt")


def edited_checkpoint(src, dst, edit):
    raw = torch.load(src, weights_only=True)
    edit(raw)
    torch.save(raw, dst)
    return dst


def test_ramp_is_linear_from_measured_to_initial_pose():
    lo = C.JOINT_LOWER
    r = Ramp(lo + 0.05, lo + 0.25, t0=10.0, duration_s=2.0, settle_s=0.5)
    np.testing.assert_allclose(r.at(9.0), lo + 0.05)
    np.testing.assert_allclose(r.at(10.0), lo + 0.05)
    np.testing.assert_allclose(r.at(11.0), lo + 0.15)
    np.testing.assert_allclose(r.at(12.0), lo + 0.25)
    np.testing.assert_allclose(r.at(50.0), lo + 0.25)
    np.testing.assert_allclose(Ramp(lo - 1.0, lo, 0.0, 1.0).at(0.0), lo)   # clipped to the joint limits
    assert not r.done(12.4) and r.done(12.5)
    assert default_checkpoint_path().name == "s3_axis.pt"
    assert default_checkpoint_path().parent.name == "policies"


def test_checkpoint_problems_are_named(ckpt, tmp_path):
    with pytest.raises(ValueError, match="policy checkpoint not found: .*nope.pt"):
        load_runtime(PolicyNodeConfig(checkpoint=str(tmp_path / "nope.pt")))
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt, or not a weights-only"):
        load_runtime(PolicyNodeConfig(checkpoint=str(bad)))
    with pytest.raises(ValueError, match="tactile modality 'u3_axis' does not match the policy's 's3_axis'"):
        load_runtime(PolicyNodeConfig(checkpoint=str(ckpt), modality="u3_axis"))
    with pytest.raises(ValueError, match="history length 20 does not match the policy's 30"):
        load_runtime(PolicyNodeConfig(checkpoint=str(ckpt), history=20))

    def ten_hz(raw):
        raw["spec"]["control_hz"] = 10.0
        raw["sim"]["control_hz"] = 10.0
    slow = edited_checkpoint(ckpt, tmp_path / "slow.pt", ten_hz)
    with pytest.raises(ValueError, match="trained at 10.0 Hz but rate_hz is 20.0 Hz"):
        load_runtime(PolicyNodeConfig(checkpoint=str(slow)))
    rt, path = load_runtime(PolicyNodeConfig(checkpoint=str(ckpt)))
    assert path == ckpt and rt.modality == "s3_axis"
    assert rt.goal.tolist() == [0.04, 0.0, 0.0]                       # the checkpoint's default displacement
    rt, _ = load_runtime(PolicyNodeConfig(checkpoint=str(ckpt), goal_m=0.07))
    assert rt.goal.tolist() == [0.07, 0.0, 0.0] and rt.builder.goal[0].tolist() == pytest.approx([0.07, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"goal_m must be in \[0, 0.15\] m"):
        PolicyNodeConfig(goal_m=0.3)
    old = edited_checkpoint(ckpt, tmp_path / "old.pt", lambda raw: raw["spec"].update(version=1))
    with pytest.raises(ValueError, match="version 1 is not supported.*retrain"):
        load_runtime(PolicyNodeConfig(checkpoint=str(old)))


class FakeHand:
    """Publishes joint states (Q0, 100 Hz) and zero tactile signs (78 Hz) on wall time."""

    def __init__(self, context, names=C.JOINT_NAMES):
        self.node = Node("fake_hand", context=context)
        self.pub_q = self.node.create_publisher(JointState, C.TOPIC_JOINT_STATES, SENSOR_QOS)
        self.pub_t = self.node.create_publisher(PointCloud2, C.TOPIC_RESKIN_TACTILE, SENSOR_QOS)
        self.names, self.joints_on = list(names), True
        self.node.create_timer(0.01, self._q)
        self.node.create_timer(1 / 78, self._t)
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while self.running:
            self.ex.spin_once(timeout_sec=0.02)

    def _q(self):
        if self.joints_on:
            self.pub_q.publish(joint_state_msg(self.node.get_clock().now().to_msg(), Q0, names=self.names))

    def _t(self):
        self.pub_t.publish(tactile_cloud(self.node.get_clock().now().to_msg(), np.zeros((16, 3))))

    def close(self):
        self.running = False
        self.thread.join(2)
        self.ex.remove_node(self.node)
        self.node.destroy_node()


def policy_proc(**overrides):
    return NodeProc("policy_node", "translation_policy", "policy_node",
                    [("translation_policy", "policy_node.yaml")], overrides)


@pytest.fixture()
def graph(tmp_path):
    mon = GraphMonitor("test_policy_monitor").start()
    yield mon, tmp_path
    mon.stop()


def wait_for(cond, timeout, sup=None):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return True
        if sup is not None:
            sup.check()
        time.sleep(0.05)
    return False


def test_ramp_then_policy_then_hold_on_stale_input_and_resume(ckpt, graph):
    mon, tmp = graph
    hand = FakeHand(mon.node.context)
    sup = Supervisor([policy_proc(checkpoint=str(ckpt), ramp_s=1.0, settle_s=0.2)], tmp / "logs")
    sup.start()
    try:
        assert wait_for(lambda: mon.count(C.TOPIC_POLICY_ACTION) >= 10, 40, sup), (tmp / "logs/policy_node.log").read_text()
        cmds = [c for _, c in mon.cmds]
        np.testing.assert_allclose(cmds[0], Q0, atol=1e-9)              # starts where the hand is: no jump
        steps = np.abs(np.diff(np.asarray(cmds[:20]), axis=0)).max(axis=1)
        # linear in time over 1 s: about 1/20 of the way per 50 ms tick (timer jitter allowed)
        assert steps.max() <= 1.5 * np.abs(C.HOME_POSE - Q0).max() / 20
        assert any(np.allclose(c, C.HOME_POSE, atol=1e-9) for c in cmds)  # reaches the policy's initial pose
        assert mon.count(C.TOPIC_POLICY_EXTRINSICS) >= 10
        # Joint states stop: the command holds, diagnostics say why; they return: the policy resumes.
        hand.joints_on = False
        time.sleep(0.6)
        n_held = len(mon.cmds)
        time.sleep(0.6)
        held = [c for _, c in mon.cmds[n_held:]]
        assert len(held) >= 8 and all(np.array_equal(h, held[0]) for h in held)
        diag = mon.diagnostics["policy_node: policy"]
        assert int(diag["holds_stale"]) > 0 and "stale input" in diag["_message"]
        n_act = mon.count(C.TOPIC_POLICY_ACTION)
        hand.joints_on = True
        assert wait_for(lambda: mon.count(C.TOPIC_POLICY_ACTION) >= n_act + 10, 10, sup)
        sup.check()
    finally:
        hand.close()
        codes = sup.stop()
    assert codes == {"policy_node": 0}


def test_non_finite_output_holds_the_last_target(ckpt, graph):
    mon, tmp = graph

    def poison(raw):
        for k, v in raw["state_dict"].items():
            if v.is_floating_point() and "weight" in k:
                v.fill_(float("nan"))
    nan_ck = edited_checkpoint(ckpt, tmp / "nan.pt", poison)
    hand = FakeHand(mon.node.context)
    sup = Supervisor([policy_proc(checkpoint=str(nan_ck), ramp_s=0.3, settle_s=0.0)], tmp / "logs")
    sup.start()
    try:
        assert wait_for(lambda: int(mon.diagnostics.get("policy_node: policy", {}).get("holds_nonfinite", 0)) >= 5, 40, sup)
        cmds = np.asarray([c for _, c in mon.cmds])
        assert np.all(np.isfinite(cmds))
        np.testing.assert_allclose(cmds[-1], C.HOME_POSE, atol=1e-9)   # held at the ramp's end
        assert mon.count(C.TOPIC_POLICY_ACTION) == 0
        assert "non-finite" in mon.diagnostics["policy_node: policy"]["_message"]
    finally:
        hand.close()
        codes = sup.stop()
    assert codes == {"policy_node": 0}


def test_wrong_joint_names_stop_the_node_naming_them(ckpt, graph):
    mon, tmp = graph
    hand = FakeHand(mon.node.context, names=[n.replace("joint_15.0", "thumb_tip") for n in C.JOINT_NAMES])
    sup = Supervisor([policy_proc(checkpoint=str(ckpt))], tmp / "logs")
    sup.start()
    try:
        proc = sup.running[0].popen
        proc.wait(timeout=40)
    finally:
        hand.close()
        sup.stop()
    log = (tmp / "logs" / "policy_node.log").read_text()
    assert proc.returncode == 2, log
    assert "does not match /allegro/joint_states" in log and "missing ['joint_15.0']" in log and "thumb_tip" in log


def test_missing_checkpoint_and_unknown_parameter_exit_2(tmp_path):
    for overrides, expect in (({"checkpoint": str(tmp_path / "gone.pt")}, "policy checkpoint not found"),
                              ({"ramp_seconds": 1.0}, "unknown parameter for policy_node: 'ramp_seconds' (did you mean 'ramp_s'?)")):
        r = subprocess.run(policy_proc(**overrides).command(), capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stdout + r.stderr
        assert expect in r.stdout + r.stderr
        assert "Traceback" not in r.stdout + r.stderr
