"""set_process_scheduling (iht_ros.rosutil) reaches every thread of the process: Linux schedules
threads, and a node's DDS threads exist before the node does, so raising only the calling thread
(what the drivers did before) left DDS's receive threads at normal priority. Read back from
/proc/self/task/*/stat (fields 41 policy, 40 rt_priority, 19 nice)."""
import os
import subprocess
import sys
import textwrap

import pytest

PROBE = textwrap.dedent('''
    import json, os, sys, threading, time
    import rclpy
    from iht_ros.rosutil import set_process_scheduling
    rclpy.init()                                   # DDS's threads start here, before any node
    node = rclpy.create_node("sched_probe")
    stop = threading.Event()
    early = threading.Thread(target=stop.wait, daemon=True); early.start()
    err = set_process_scheduling(realtime_priority=int(sys.argv[1]), nice=int(sys.argv[2]))
    late = threading.Thread(target=stop.wait, daemon=True); late.start()   # started after: inherits
    rows = []
    for tid in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{tid}/comm") as f:
            comm = f.read().strip()
        with open(f"/proc/self/task/{tid}/stat") as f:
            rest = f.read().rsplit(")", 1)[1].split()
        rows.append((comm, int(rest[38]), int(rest[37]), int(rest[16])))   # policy, rt_priority, nice
    print(json.dumps({"error": err, "threads": rows}))
    stop.set(); node.destroy_node(); rclpy.shutdown()
''')


def probe(tmp_path, prio: int, nice: int) -> dict:
    import json
    script = tmp_path / "probe.py"
    script.write_text(PROBE)
    r = subprocess.run([sys.executable, str(script), str(prio), str(nice)], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def can_use_fifo() -> bool:
    try:
        return os.sched_get_priority_max(os.SCHED_FIFO) > 0 and subprocess.run(
            ["chrt", "-f", "1", "true"], capture_output=True).returncode == 0
    except (OSError, FileNotFoundError):
        return False


@pytest.mark.skipif(not can_use_fifo(), reason="no permission for SCHED_FIFO here")
def test_realtime_reaches_every_thread_dds_included(tmp_path):
    r = probe(tmp_path, 7, 0)
    assert r["error"] == ""
    assert any(c.startswith("dds.") for c, *_ in r["threads"]), r      # the probe sees DDS's threads
    assert {(pol, prio) for _, pol, prio, _ in r["threads"]} == {(1, 7)}, r   # SCHED_FIFO 7, all of them


def test_nice_reaches_every_thread_dds_included(tmp_path):
    r = probe(tmp_path, 0, 3)
    assert r["error"] == ""
    assert {n for *_, n in r["threads"]} == {min(19, os.nice(0) + 3)}, r


MONITOR_PROBE = textwrap.dedent('''
    import json, os, subprocess, sys, threading, time
    from iht_bringup.graph_monitor import GraphMonitor
    def nice_of(tid):
        with open(f"/proc/self/task/{tid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[16])
    mon = GraphMonitor("nice_probe", topics=(), nice=int(sys.argv[1])).start()
    time.sleep(0.5)                                 # the spin thread has niced itself
    main = threading.get_native_id()
    spin = mon._thread.native_id
    others = [nice_of(t) for t in map(int, os.listdir("/proc/self/task")) if t not in (main, spin)]
    child = subprocess.run([sys.executable, "-c", "import os; print(os.nice(0))"], capture_output=True, text=True)
    print(json.dumps({"main": nice_of(main), "spin": nice_of(spin), "others": others, "child": int(child.stdout)}))
    mon.stop()
''')


def test_the_supervisors_monitor_yields_the_cpu_but_not_the_nodes_it_starts(tmp_path):
    """GraphMonitor(nice=10): its spin thread is at +10; DDS's threads are not (they must keep
    receiving into the queues) and the calling thread is not, so the processes it starts
    afterwards (the graph's nodes) run at the normal 0."""
    import json
    script = tmp_path / "mon.py"
    script.write_text(MONITOR_PROBE)
    r = subprocess.run([sys.executable, str(script), "10"], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST"))
    assert r.returncode == 0, r.stdout + r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    base = os.nice(0)
    assert got["main"] == base and got["child"] == base, got
    assert got["spin"] == min(19, base + 10) and got["others"] and all(n == base for n in got["others"]), got
