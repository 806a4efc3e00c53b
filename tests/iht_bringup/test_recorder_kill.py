"""A recording killed with SIGKILL while every contract topic streams (benchmarks/
recorder_publisher.py, ~857 messages/s) is recoverable with standard tools: after
``python -m tactile_iht.io reindex BAG`` rosbags' rosbag2.Reader and mcap's indexed reader
(make_reader: get_summary, iter_messages) open it and agree with each other, and what was lost
is what the recorder's flush_interval_s allows: the messages of the last flush interval before
the kill, nothing earlier (every scheduled stamp up to there is in the bag once)."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_prefix

from tactile_iht.io import read_bag, verify_bag

ROOT = Path(__file__).resolve().parents[2]
PUBLISHER = ROOT / "benchmarks" / "recorder_publisher.py"
RECORDER = Path(get_package_prefix("iht_bringup")) / "lib" / "iht_bringup" / "recorder_node"
RATES = {"/allegro/joint_states": 300.0, "/reskin/raw": 78.0, "/reskin/tactile": 78.0, "/object/pose": 240.0,
         "/allegro/joint_cmd": 20.0, "/policy/action": 20.0, "/policy/extrinsics": 20.0, "/diagnostics": 1.0,
         "/clock": 100.0}
FLUSH_S = 0.5
# Beyond the flush interval: delivery to the recorder, its 5 ms drain, the chunk write itself.
SLACK_S = 0.25


def _env(tmp_path):
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", HOME=str(tmp_path))


@pytest.mark.slow
def test_a_sigkilled_recording_is_recoverable_and_loses_at_most_one_flush_interval(tmp_path):
    bag = tmp_path / "bag"
    rec = subprocess.Popen([str(RECORDER), "--ros-args", "-p", f"output:={bag}", "-p", f"flush_interval_s:={FLUSH_S}",
                            "-p", "labels:=policy=scripted,object=cylinder"],
                           env=_env(tmp_path), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(rec.stdout.readline, "")), daemon=True)
    reader.start()
    counts_file = tmp_path / "counts.json"
    pub = subprocess.Popen([sys.executable, str(PUBLISHER), "--seconds", "7", "--counts", str(counts_file)],
                           env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while not any("receiving /allegro/joint_states" in ln for ln in lines):
            assert time.monotonic() < deadline and rec.poll() is None, "".join(lines)
            time.sleep(0.02)
        time.sleep(3.0)                      # mid-stream: every topic flowing
        t_kill = time.time()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(timeout=10)
        pub_out, _ = pub.communicate(timeout=60)
    finally:
        for p in (rec, pub):
            if p.poll() is None:
                p.kill()
                p.wait()
    assert rec.returncode == -signal.SIGKILL and pub.returncode == 0, pub_out
    published = json.loads(counts_file.read_text())
    t0 = published["t0"]
    slack = SLACK_S + published["max_late_s"]    # a late publisher sent its scheduled messages later
    assert not (bag / "metadata.yaml").exists()

    r = subprocess.run([sys.executable, "-m", "tactile_iht.io", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=120, env=_env(tmp_path))
    print(r.stdout, r.stderr)
    # 1 only if the kill landed inside a chunk's write (that chunk's bytes are kept as .orig)
    assert r.returncode in (0, 1) and r.stdout.startswith("[reindex] "), r.stdout + r.stderr
    assert verify_bag(bag) == []

    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    with Reader(bag) as rb:
        rb_counts = {c.topic: c.msgcount for c in rb.connections}
        rb_iter: dict[str, int] = {}
        for c, _, _ in rb.messages():
            rb_iter[c.topic] = rb_iter.get(c.topic, 0) + 1
    with open(next(bag.glob("*.mcap")), "rb") as f:
        mr = make_reader(f)
        summary = mr.get_summary()
        mc_stats = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        mc_iter: dict[str, int] = {}
        for _, ch, _ in mr.iter_messages():
            mc_iter[ch.topic] = mc_iter.get(ch.topic, 0) + 1
    assert rb_counts == rb_iter == mc_stats == mc_iter
    assert set(rb_counts) == set(RATES)

    b = read_bag(bag)
    assert b.labels == {"policy": "scripted", "object": "cylinder"}    # the labels survive the kill
    lost_total, bound_total = 0, 0.0
    report = {}
    for topic, rate in RATES.items():
        k = np.round((b[topic].stamp_ns / 1e9 - t0) * rate).astype(np.int64)   # scheduled index of each message
        assert len(np.unique(k)) == len(k) and k[0] == 0, topic            # no duplicate, from the first
        assert np.array_equal(k, np.arange(len(k))), f"{topic}: a gap before the end"
        before_kill = int(np.floor((t_kill - t0) * rate)) + 1              # scheduled at or before the kill
        safe = int(np.floor((t_kill - FLUSH_S - slack - t0) * rate)) + 1
        assert len(k) >= safe, f"{topic}: {len(k)} in the bag, {safe} were due before the last flush interval"
        lost = before_kill - len(k)
        lost_total += max(lost, 0)
        bound_total += rate * (FLUSH_S + slack) + 1
        report[topic] = (before_kill, len(k))
    print(f"published before the kill / in the bag: {report}; lost {lost_total} messages "
          f"(bound {bound_total:.0f} = {sum(RATES.values()):.0f}/s x ({FLUSH_S} + {slack:.3f}) s + 1 per topic)")
    assert lost_total <= bound_total
    last_log = max(float(b[t].recv[-1]) for t in RATES if len(b[t]))
    assert t_kill - last_log <= FLUSH_S + slack, f"the bag ends {t_kill - last_log:.3f} s before the kill"
