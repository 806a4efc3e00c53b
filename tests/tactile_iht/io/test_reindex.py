"""python -m tactile_iht.io reindex: a killed writer's bag becomes one that rosbags'
rosbag2.Reader and the mcap indexed reader open, with every message the file held (same bytes,
times, sequence), its labels and QoS; a file cut mid-record keeps its original bytes beside the
repaired file; bad input is one line and a non-zero exit with nothing written; a finished bag
is left as it is; an error while rebuilding leaves the original untouched."""
import hashlib
import subprocess
import sys
import textwrap

import pytest
import yaml

from tactile_iht.io import BagWriter, qos_dict, read_bag, synth, verify_bag

T0 = 1_700_000_000_000_000_000
LABELS = {"policy": "s3_axis", "object": "cylinder", "tilt_deg": "5"}


def _killed_bag(path, n=400, flush_at=(99, 199, 299), compression="zstd"):
    """A BagWriter process that dies (os._exit: no close, like SIGKILL) after len(flush_at)
    flushed chunks and part of one more: messages k < flush_at[-1] + 1 are in the file."""
    code = textwrap.dedent(f"""
        import os
        from tactile_iht.io import BagWriter, qos_dict, synth
        w = BagWriter({str(path)!r}, flush_interval_s=1000, compression={compression!r}, custom_data={LABELS!r})
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock', [qos_dict('best_effort', depth=1)])
        w.add_topic('/object/pose', 'geometry_msgs/msg/PoseStamped', [qos_dict(depth=7)])
        for k in range({n}):
            w.write('/clock', synth.clock_cdr(k), {T0} + 2 * k)
            w.write('/object/pose', synth.pose_cdr(k, (0.0, 0.001 * k, 0.0)), {T0} + 2 * k + 1, {T0} + k)
            if k in {tuple(flush_at)!r}:
                w.flush()
        os._exit(0)
    """)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    return path


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "tactile_iht.io", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def _stream(file):
    """(topic, log_time, publish_time, sequence, data) of every message, by mcap's stream read
    (an unfinished file ends without footer: the read stops there)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    chans, out = {}, []
    try:
        for rec in StreamReader(str(file), validate_crcs=True).records:
            if isinstance(rec, Channel):
                chans[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((chans[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence, bytes(rec.data)))
    except EndOfFile:
        pass
    return out


def _rosbags_and_mcap_counts(bag):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    with Reader(bag) as r:
        rb = {c.topic: c.msgcount for c in r.connections}
        rb_iter = {}
        for c, _, _ in r.messages():
            rb_iter[c.topic] = rb_iter.get(c.topic, 0) + 1
    with open(next(bag.glob("*.mcap")), "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        stats = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        indexed = {}
        for _, ch, _ in reader.iter_messages():
            indexed[ch.topic] = indexed.get(ch.topic, 0) + 1
    return rb, rb_iter, stats, indexed


def test_a_killed_writers_bag_opens_in_rosbags_and_mcap_after_reindex(tmp_path):
    bag = _killed_bag(tmp_path / "k")
    mcap = bag / "k_0.mcap"
    before = _stream(mcap)
    assert len(before) == 600 and not (bag / "metadata.yaml").exists()
    from rosbags.rosbag2 import Reader
    with pytest.raises(Exception):          # what the tester found: no metadata.yaml, no footer
        Reader(bag).open()
    r = _cli("reindex", bag)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.count("\n") == 1 and "600 messages" in r.stdout and "every record kept" in r.stdout
    expected = {"/clock": 300, "/object/pose": 300}
    assert _rosbags_and_mcap_counts(bag) == (expected,) * 4
    assert _stream(mcap) == before          # same bytes, log and publish times, sequence numbers, order
    assert verify_bag(bag) == []
    b = read_bag(bag)
    assert b.problems == [] and b.labels == LABELS
    assert b.topics["/clock"].qos[0]["reliability"] == "best_effort" and b.topics["/object/pose"].qos[0]["depth"] == 7
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 600 and info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 2 * 299 + 1
    # a second run finds it consistent and changes nothing
    digest = hashlib.sha256(mcap.read_bytes()).hexdigest()
    r = _cli("reindex", bag)
    assert r.returncode == 0 and "nothing changed" in r.stdout
    assert hashlib.sha256(mcap.read_bytes()).hexdigest() == digest


def test_a_file_cut_mid_record_keeps_its_original_bytes(tmp_path):
    bag = _killed_bag(tmp_path / "c", compression="none")
    mcap = bag / "c_0.mcap"
    data = mcap.read_bytes()
    cut = data.rfind(synth.clock_cdr(250))            # inside the third chunk (messages 200..299)
    mcap.write_bytes(data[:cut])
    original = mcap.read_bytes()
    r = _cli("reindex", bag)
    assert r.returncode == 1, r.stdout + r.stderr
    line = r.stdout.strip()
    assert "\n" not in line and "truncated mid-record at byte" in line and "Chunk record" in line, line
    assert "c_0.mcap.orig" in line
    assert (bag / "c_0.mcap.orig").read_bytes() == original      # nothing thrown away
    expected = {"/clock": 200, "/object/pose": 200}                # the two complete chunks
    assert _rosbags_and_mcap_counts(bag) == (expected,) * 4
    assert verify_bag(bag) == [] and read_bag(bag).labels == LABELS


@pytest.mark.parametrize("case", ["missing", "not_a_bag", "not_mcap", "empty", "a_file"])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, case):
    target = tmp_path / "b"
    if case != "missing":
        target.mkdir()
    if case == "not_a_bag":
        (target / "notes.txt").write_text("hello")
    elif case == "not_mcap":
        (target / "b_0.mcap").write_bytes(b"\x00garbage" * 100)
    elif case == "empty":
        (target / "b_0.mcap").write_bytes(b"")
    elif case == "a_file":
        _killed_bag(target / "k")
        target = target / "k" / "k_0.mcap"
    listing = sorted(p.name for p in tmp_path.rglob("*"))
    r = _cli("reindex", target)
    assert r.returncode == 2
    assert r.stdout == "" and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    want = {"missing": "does not exist", "not_a_bag": "holds no .mcap file", "not_mcap": "is not an MCAP file",
            "empty": "is empty", "a_file": "is a file, not a bag directory"}[case]
    assert r.stderr.startswith("[reindex] error: ") and want in r.stderr and str(target) in r.stderr
    assert sorted(p.name for p in tmp_path.rglob("*")) == listing


def test_an_error_while_rebuilding_leaves_the_original_untouched(tmp_path, monkeypatch):
    from mcap.writer import Writer

    from tactile_iht.io.reindex import reindex_bag
    bag = _killed_bag(tmp_path / "e")
    original = (bag / "e_0.mcap").read_bytes()

    def fail(self):
        raise OSError("disk full")
    monkeypatch.setattr(Writer, "finish", fail)
    with pytest.raises(OSError, match="disk full"):
        reindex_bag(bag)
    assert sorted(p.name for p in bag.iterdir()) == ["e_0.mcap"]
    assert (bag / "e_0.mcap").read_bytes() == original


def test_a_finished_bag_is_left_as_it_is(tmp_path):
    with BagWriter(tmp_path / "f", custom_data=LABELS) as w:
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock", [qos_dict()])
        for k in range(10):
            w.write("/clock", synth.clock_cdr(k), T0 + k)
    files = {p.name: p.read_bytes() for p in (tmp_path / "f").iterdir()}
    r = _cli("reindex", tmp_path / "f")
    assert r.returncode == 0 and "finished and consistent (10 messages); nothing changed" in r.stdout
    assert {p.name: p.read_bytes() for p in (tmp_path / "f").iterdir()} == files
