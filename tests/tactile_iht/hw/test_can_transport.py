"""PythonCanTransport on udp_multicast (every bus receives its own frames) tells its own echoes
from another transmitter's frames also after a receive stall: the driver sends ~1,200 frames/s
(4 torque frames at 300 Hz), and an overloaded machine can starve its receive thread for a few
hundred ms. The record of sent frames used to hold 256 frames: after a 0.5 s stall the oldest
echoes were no longer recognised and the driver faulted on "another transmitter" (seen as a false
fault on id 0x180, finger 0's torque). Runs in a private network namespace (unshare -n)."""
import json
import shutil
import subprocess
import sys
import textwrap

import pytest

PROBE = textwrap.dedent("""
    import json, sys, time
    from tactile_iht.hw import allegro_can as P
    from tactile_iht.hw.can_transport import PythonCanTransport
    port = int(sys.argv[1])
    me = PythonCanTransport("udp_multicast", "239.74.163.9", 0, port=port)
    other = PythonCanTransport("udp_multicast", "239.74.163.9", 0, port=port)
    # 0.5 s of the driver's traffic (1,200 frames/s, every frame different, as a PD's torques are)
    # sent while nothing is received: a stalled receive thread. The kernel queues the first ~256
    # echoes and drops the rest.
    sent = 0
    for k in range(150):
        for fr in P.torque_frames([0.004 * k] * 16, 0):
            me.send(fr)
            sent += 1
    time.sleep(0.05)
    got = []
    while (rx := me.recv(0.2)) is not None:      # the receive thread catches up
        got.append(f"0x{rx.frame.can_id:03X}")
    other.send(P.system_off(0))                   # then one frame from a second transmitter
    while (rx := me.recv(0.2)) is not None:
        got.append(f"0x{rx.frame.can_id:03X}")
    print("RESULT " + json.dumps({"sent": sent, "received_as_foreign": got}))
""")


def netns_ok() -> bool:
    return shutil.which("unshare") is not None and subprocess.run(["unshare", "-n", "true"]).returncode == 0


@pytest.mark.skipif(not netns_ok(), reason="needs unshare -n (root) for cross-process virtual CAN")
def test_own_echoes_after_a_receive_stall_are_not_another_transmitter(tmp_path):
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    net = "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; "
    p = subprocess.run(["unshare", "-n", "bash", "-c", f"{net} exec {sys.executable} {script} 43190"],
                       capture_output=True, text=True, timeout=60)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    assert p.returncode == 0 and lines, p.stdout[-2000:] + p.stderr[-2000:]
    r = json.loads(lines[-1][7:])
    assert r["sent"] == 600
    # the other transmitter's System OFF (0x41 << 2 = 0x104) is the only frame that is not ours
    assert r["received_as_foreign"] == ["0x104"], r
