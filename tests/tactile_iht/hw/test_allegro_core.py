"""tactile_iht.hw.allegro_core without ROS or a network namespace: the driver core in its own
process on a python-can virtual bus (process-local, so the core hears no hand): errors cross the
process boundary by kind, a hung core is killed and the hand stopped from this side, cleanup
starts a fresh core, and close ends the process. The hand-and-wire cases (the core or the node
killed while tracking) are in tests/allegro_driver/test_allegro_node.py."""
import os
import signal
import time

import can
import numpy as np
import pytest

from tactile_iht.hw import allegro_can as P
from tactile_iht.hw.allegro_core import HandProcess
from tactile_iht.hw.allegro_hand import AllegroConfig, CommandError, ConfigureError


def config(channel):
    return AllegroConfig(can_interface="virtual", can_channel=channel, configure_timeout_s=0.2)


def test_errors_cross_by_kind_and_close_ends_the_core(tmp_path):
    logs = []
    hp = HandProcess(config("core_errors"), log=lambda level, msg: logs.append((level, msg)))
    try:
        assert hp.proc.pid != os.getpid() and hp.proc.is_alive()
        assert hp.state == "unconfigured"
        with pytest.raises(ConfigureError, match="no hand info and no a full position set"):
            hp.configure()          # nobody answers on the core's own virtual bus
        with pytest.raises(CommandError, match="16 positions"):
            hp.set_command(np.zeros(3))
        s = hp.stats()
        assert s["core_pid"] == hp.proc.pid and s["state"] == "unconfigured" and s["rejected_commands"] == 1
        assert hp.health() == ("error", "unconfigured")
    finally:
        hp.close()
    assert hp.proc.exitcode == 0 and hp.state == "closed"
    hp.close()   # idempotent


def test_a_hung_core_is_killed_and_the_hand_stopped_from_this_side():
    """A core that stops answering (SIGSTOP: alive, silent) is killed after call_timeout_s, the
    stop sequence goes out on this process's own bus handle (zero torque on all four fingers,
    System OFF, period 0, in that order), health() is an error naming it, and cleanup() starts a
    fresh core."""
    cfg = config("core_hang")
    listener = can.Bus(interface="virtual", channel="core_hang", receive_own_messages=False)
    logs = []
    hp = HandProcess(cfg, log=lambda level, msg: logs.append((level, msg)), call_timeout_s=0.5)
    try:
        first = hp.proc.pid
        os.kill(first, signal.SIGSTOP)
        t0 = time.monotonic()
        assert hp.state == "fault"               # the call that found it hung
        assert 0.5 <= time.monotonic() - t0 < 3.0
        level, msg = hp.health()
        assert level == "error" and f"pid {first}" in msg and "did not answer state within 0.5 s; killed" in msg \
            and "System OFF, period 0 sent from allegro_node" in msg, msg
        assert any(lv == "error" and "FAULT: " in m for lv, m in logs), logs
        frames = []
        while (m := listener.recv(0.2)) is not None:
            frames.append((m.arbitration_id, bytes(m.data)))
        dev = cfg.device_id
        expected = [(f.can_id, bytes(f.data)) for f in P.torque_frames(np.zeros(16), dev)
                    + [P.system_off(dev), P.period(0, 0, 0, dev)]]
        assert frames == expected, frames
        hp.cleanup()                             # a fresh core, unconfigured
        second = hp.proc.pid
        assert second != first and hp.state == "unconfigured" and hp.health() == ("error", "unconfigured")
        hp.proc.kill()                           # lost while unconfigured: configure starts a fresh one
        hp.proc.join(5)
        with pytest.raises(ConfigureError, match="no hand info"):
            hp.configure()
        assert hp.proc.pid not in (first, second) and hp.proc.is_alive()
    finally:
        hp.close()
        listener.shutdown()
    assert hp.proc.exitcode == 0
