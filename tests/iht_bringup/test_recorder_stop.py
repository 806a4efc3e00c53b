"""recorder_node stopped the normal way (SIGINT, as the supervisor stops it first, and SIGTERM)
many times while a stress publisher (tests/iht_bringup/stress_publisher.py) still streams at
full rate: every bag must hold exactly what the recorder says it wrote. Per bag, these must all
be equal: the recorder's closing line, metadata.yaml, the MCAP summary's statistics, the mcap
library's indexed read and its stream read (CRCs checked), and rosbags' AnyReader, per topic.

Most runs use the smallest chunk (1 KiB, a chunk finalized every few messages), so that a
stop signal is likely to land inside the MCAP writer's chunk finalization: before the fix, where
rclpy's SIGINT raised KeyboardInterrupt in the middle of a write, 8 of 10 such runs were damaged
(summary counting a message the file lacks, a record with a garbage length)."""
import ast
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from ament_index_python.packages import get_package_prefix

ROOT = Path(__file__).resolve().parents[2]
STRESS = Path(__file__).resolve().parent / "stress_publisher.py"
RECORDER = Path(get_package_prefix("iht_bringup")) / "lib" / "iht_bringup" / "recorder_node"
TOPICS = ("/allegro/joint_states", "/reskin/raw")
# (stop signal, chunk size, seconds recorded after both subscriptions are up)
RUNS = [(signal.SIGINT, 1024, 0.3), (signal.SIGINT, 1 << 20, 0.8), (signal.SIGINT, 1024, 0.5),
        (signal.SIGTERM, 1024, 0.4), (signal.SIGINT, 1024, 0.7), (signal.SIGTERM, 1 << 20, 0.6),
        (signal.SIGINT, 1024, 0.4), (signal.SIGINT, 1024, 0.6)]


def _env(tmp_path):
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", HOME=str(tmp_path))


def _wait_for(path: Path, needles, proc, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        text = path.read_text(errors="replace") if path.exists() else ""
        if all(n in text for n in needles):
            return text
        assert proc.poll() is None, f"{proc.args[0]} exited with {proc.returncode}:\n{text}"
        assert time.monotonic() < deadline, f"no {needles} after {timeout_s} s:\n{text}"
        time.sleep(0.05)


def bag_counts(bag: Path) -> dict[str, dict[str, int] | str]:
    """Per-topic message counts of one bag by every reader (a reader that fails gives its error)."""
    from mcap.reader import make_reader
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    from rosbags.highlevel import AnyReader
    from tactile_iht.io.types import typestore
    out: dict[str, dict[str, int] | str] = {}
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    out["metadata.yaml"] = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    out["metadata.yaml total"] = {"*": meta["message_count"]}
    mcap = next(bag.glob("*.mcap"))
    try:
        with open(mcap, "rb") as f:
            r = make_reader(f)
            s = r.get_summary()
            names = {cid: c.topic for cid, c in s.channels.items()}
            out["mcap summary"] = {names[cid]: n for cid, n in s.statistics.channel_message_counts.items()}
            out["mcap summary total"] = {"*": s.statistics.message_count}
            idx: dict[str, int] = {}
            for _, ch, _ in r.iter_messages():
                idx[ch.topic] = idx.get(ch.topic, 0) + 1
            out["mcap indexed read"] = idx
    except Exception as e:  # noqa: BLE001 - named in the failure
        out["mcap summary"] = f"{type(e).__name__}: {e}"
    try:
        stream: dict[str, int] = {}
        chans: dict[int, str] = {}
        with open(mcap, "rb") as f:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Channel):
                    chans[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    stream[chans[rec.channel_id]] = stream.get(chans[rec.channel_id], 0) + 1
        out["mcap stream read"] = stream
    except Exception as e:  # noqa: BLE001
        out["mcap stream read"] = f"{type(e).__name__}: {e} (after {sum(stream.values())} messages)"
    try:
        rb: dict[str, int] = {}
        with AnyReader([bag], default_typestore=typestore()) as r:
            for c, _, _ in r.messages():
                rb[c.topic] = rb.get(c.topic, 0) + 1
        out["rosbags AnyReader"] = rb
    except Exception as e:  # noqa: BLE001
        out["rosbags AnyReader"] = f"{type(e).__name__}: {e}"
    return out


@pytest.mark.slow
def test_a_recorder_stopped_at_full_rate_writes_every_message_it_counts(tmp_path):
    pub_log = tmp_path / "stress.log"
    with open(pub_log, "w") as log:
        pub = subprocess.Popen([sys.executable, str(STRESS)], env=_env(tmp_path), cwd=tmp_path,
                               stdout=log, stderr=subprocess.STDOUT)
    damaged = []
    totals = []
    try:
        for i, (sig, chunk, record_s) in enumerate(RUNS):
            bag, log_path = tmp_path / f"bag{i}", tmp_path / f"recorder{i}.log"
            with open(log_path, "w") as log:
                rec = subprocess.Popen([str(RECORDER), "--ros-args", "-p", f"output:={bag}",
                                        "-p", f"chunk_size:={chunk}", "-p", f"topics:=[{','.join(TOPICS)}]"],
                                       env=_env(tmp_path), cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
            try:
                _wait_for(log_path, [f"recording {t} " for t in TOPICS], rec, 30.0)
                time.sleep(record_s)
                assert pub.poll() is None, pub_log.read_text()  # still streaming when the stop comes
                rec.send_signal(sig)
                rc = rec.wait(timeout=20)
            finally:
                if rec.poll() is None:
                    rec.kill()
                    rec.wait()
            text = log_path.read_text(errors="replace")
            m = re.search(r"bag closed: \S+ \((\d+) messages: (\{.*\})\)", text)
            assert rc == 0 and m and "Traceback" not in text, f"run {i} ({sig.name}): rc {rc}\n{text}"
            said = ast.literal_eval(m.group(2))
            assert sum(said.values()) == int(m.group(1))
            counts = bag_counts(bag)
            totals.append(sum(said.values()))
            bad = {k: v for k, v in counts.items()
                   if v != ({"*": sum(said.values())} if k.endswith("total") else said)}
            if bad or not all(said.get(t, 0) > 0 for t in TOPICS):
                damaged.append(f"run {i} ({sig.name}, chunk {chunk} B): the recorder says {said}; {bad}")
    finally:
        pub.send_signal(signal.SIGINT)
        try:
            pub.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pub.kill()
            pub.wait()
    print(f"messages per bag: {totals}")
    assert not damaged, f"{len(damaged)} of {len(RUNS)} bags damaged:\n" + "\n".join(damaged)
