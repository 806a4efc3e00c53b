"""run_node finalises the DDS participant before the process exits, also for a lifecycle node that
froze the garbage collector (allegro_node does both).

The fault this guards against: rclpy finalises the rmw context when the last Python object holding
it is freed. A lifecycle node's state machine holds the node handle, so ``destroy_node()`` does not
free it; the node sits in a reference cycle (its driver holds its bound methods), and after
``gc.freeze()`` that cycle is never collected. The participant then outlived the interpreter and
Fast DDS deleted it from a static destructor inside ``exit()`` while rmw's graph listener thread
still waited on it: allegro_node died by SIGSEGV at its stop in some runs (core dump in
``node_listener -> __rmw_wait``). The observable here is deterministic: Fast DDS names its
participant's threads ``dds.ev.*`` / ``dds.udp.*``; after run_node returns there must be none."""
import os
import subprocess
import sys
import textwrap

import pytest

PROBE = textwrap.dedent("""
    import gc, os, signal, sys
    from rclpy.lifecycle import Node as LifecycleNode
    import iht_ros.rosutil as R

    def dds_threads():
        names = (open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
        return sorted(n for n in names if n.startswith(("dds.ev", "dds.udp")))

    class FrozenLifecycleNode(LifecycleNode):
        def __init__(self):
            super().__init__("frozen_lifecycle_probe")
            self.on_tick = self.tick          # a cycle destroy_node() does not break
            self.ticks = 0
            self.create_timer(0.05, self.tick)
            gc.freeze()
            print("running:", dds_threads(), flush=True)

        def tick(self):
            self.ticks += 1
            if self.ticks == 3:
                os.kill(os.getpid(), signal.SIGINT)

    if sys.argv[2] == "no-release":      # the code before the fix, to show the probe sees the fault
        R._release_rmw = lambda: None
    code = R.run_node(FrozenLifecycleNode, deferred_stop=sys.argv[1] == "deferred")
    print("exit code:", code, flush=True)
    print("after:", dds_threads(), flush=True)
""")


def probe(tmp_path, mode: str, release: str) -> dict[str, str]:
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run([sys.executable, str(script), mode, release], capture_output=True, text=True, timeout=60,
                       env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    return dict(line.split(": ", 1) for line in r.stdout.splitlines() if ": " in line)


@pytest.mark.parametrize("mode", ["deferred", "default"])
def test_the_participant_is_gone_when_run_node_returns(tmp_path, mode):
    out = probe(tmp_path, mode, "release")
    assert "dds.ev.0" in out["running"]            # the probe sees the participant while it runs
    assert out["exit code"] == "0"
    assert out["after"] == "[]", out


def test_without_the_release_the_frozen_lifecycle_node_leaks_its_participant(tmp_path):
    # the mechanism of the shutdown crash, so the test above cannot pass vacuously
    out = probe(tmp_path, "deferred", "no-release")
    assert "dds.ev.0" in out["after"], out
