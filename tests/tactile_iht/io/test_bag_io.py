"""BagWriter / read_bag: round trip of every contract type against the values written, the
Jazzy metadata layout, compatibility with rosbags and mcap-ros2-support, crash safety and the
errors for bad bags."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml

from tactile_iht import constants as C
from tactile_iht.io import (BagCorruptError, BagWriteError, BagWriter, MissingTopicError, UnknownTypeError,
                            read_bag, verify_bag)
from tactile_iht.io import synth
from tactile_iht.io.types import TOPIC_TYPES, typestore

T0 = 1_700_000_000_000_000_000


def test_round_trip_of_every_contract_type(tmp_path):
    bag_dir = tmp_path / "bag"
    field = np.arange(48, dtype=np.float64).reshape(16, 3) * 1e-6
    with BagWriter(bag_dir, custom_data={"policy": "s3_axis", "tilt_deg": 5}) as w:
        for topic in (C.TOPIC_JOINT_STATES, C.TOPIC_RESKIN_RAW, C.TOPIC_OBJECT_POSE, C.TOPIC_DIAGNOSTICS,
                      C.TOPIC_CLOCK, C.TOPIC_POLICY_EXTRINSICS):
            w.add_topic(topic, TOPIC_TYPES[topic])
        names = list(reversed(C.JOINT_NAMES))  # out of order: must come back in contract order
        w.write(C.TOPIC_JOINT_STATES, synth.joint_state_cdr(T0 + 5, np.arange(16.0)[::-1], names=names), T0 + 10)
        w.write(C.TOPIC_RESKIN_RAW, synth.raw_cloud_cdr(T0, field, np.full(16, 31.5)), T0 + 11)
        w.write(C.TOPIC_OBJECT_POSE, synth.pose_cdr(T0, (0.1, 0.2, 0.3), (0.0, 0.0, 0.6, 0.8)), T0 + 12)
        w.write(C.TOPIC_DIAGNOSTICS, synth.diagnostics_cdr(T0, [("allegro", 1, "slow", {"rate_hz": "290.5"})]), T0 + 13)
        w.write(C.TOPIC_CLOCK, synth.clock_cdr(2_500_000_000), T0 + 14)
        w.write(C.TOPIC_POLICY_EXTRINSICS, synth.joint_state_cdr(T0, np.arange(8.0), names=C.EXTRINSICS_NAMES), T0 + 15)
    bag = read_bag(bag_dir)
    assert bag.problems == [] and not bag.partial
    assert bag.labels == {"policy": "s3_axis", "tilt_deg": "5"}
    js = bag.joints()
    assert js.names == C.JOINT_NAMES
    np.testing.assert_array_equal(js.position[0], np.arange(16.0))  # reversed twice
    assert np.all(np.isnan(js.velocity))                            # not sent -> NaN
    assert js.stamp_ns[0] == T0 + 5 and js.recv_ns[0] == T0 + 10
    raw = bag.cloud(C.TOPIC_RESKIN_RAW)
    assert raw.fields == ("x", "y", "z", "bx", "by", "bz", "temperature") and raw.frame_id == C.FRAME_PAD
    np.testing.assert_allclose(raw.field("bx", "by", "bz")[0], field, rtol=1e-6)   # float32 on the wire
    np.testing.assert_allclose(raw.field("x", "y", "z")[0], C.TAXEL_POS_PAD, rtol=1e-6)
    np.testing.assert_allclose(raw.field("temperature")[0], 31.5)
    pose = bag.pose()
    np.testing.assert_array_equal(pose.position[0], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(pose.quat_wxyz[0], [0.8, 0.0, 0.0, 0.6])
    assert pose.frame_id == "world"
    d = bag.diagnostics()
    assert d.names() == ["allegro"]
    np.testing.assert_array_equal(d.value("allegro", "rate_hz")[1], [290.5])
    np.testing.assert_array_equal(d.level("allegro")[1], [1])
    assert bag[C.TOPIC_CLOCK].stamp_ns[0] == 2_500_000_000
    z = bag.joints(C.TOPIC_POLICY_EXTRINSICS)
    assert z.names == C.EXTRINSICS_NAMES
    np.testing.assert_array_equal(z.position[0], np.arange(8.0))


def test_metadata_is_the_jazzy_v9_layout(tmp_path):
    counts = synth.write_synthetic_bag(tmp_path / "b", duration_s=0.5, topics=[C.TOPIC_JOINT_STATES, C.TOPIC_JOINT_CMD])
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["b_0.mcap"] and meta["files"][0]["path"] == "b_0.mcap"
    assert meta["message_count"] == sum(counts.values()) == 151 + 11
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    js = topics[C.TOPIC_JOINT_STATES]
    assert js["message_count"] == 151
    assert js["topic_metadata"]["type"] == "sensor_msgs/msg/JointState"
    assert js["topic_metadata"]["serialization_format"] == "cdr"
    assert js["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    qos = js["topic_metadata"]["offered_qos_profiles"][0]
    assert qos["reliability"] == "best_effort" and qos["history"] == "keep_last" and qos["depth"] == 5
    assert topics[C.TOPIC_JOINT_CMD]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    # 0.5 s of 300 Hz stamps: first to last receive time
    assert meta["duration"]["nanoseconds"] == round(0.5 * 1e9)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0 + 1_000_000


def test_other_readers_agree(tmp_path):
    """rosbags (AnyReader, its own metadata and MCAP parser) and mcap-ros2-support (schema from
    the file) read the same messages and values."""
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader
    counts = synth.write_synthetic_bag(tmp_path / "b", duration_s=1.0)
    with AnyReader([tmp_path / "b"], default_typestore=typestore()) as r:
        by_topic = {c.topic: c.msgcount for c in r.connections}
        ys = [r.deserialize(raw, c.msgtype).pose.position.y for c, _, raw in r.messages()
              if c.topic == C.TOPIC_OBJECT_POSE]
    assert by_topic == counts
    mc: dict[str, int] = {}
    for m in read_ros2_messages(str(tmp_path / "b" / "b_0.mcap")):
        mc[m.channel.topic] = mc.get(m.channel.topic, 0) + 1
    assert mc == counts
    np.testing.assert_allclose(ys, read_bag(tmp_path / "b").pose().position[:, 1])
    np.testing.assert_allclose(ys[-1], 0.01 * 1.0)  # the scripted motion: 1 cm/s for 1 s


def test_killed_writer_leaves_everything_up_to_its_last_chunk(tmp_path):
    """A writer SIGKILLed (os._exit) after 3 flushed chunks and half a fourth: the reader gets the
    flushed messages, reports a partial bag, and needs no metadata.yaml."""
    code = textwrap.dedent(f"""
        import os
        from tactile_iht.io import BagWriter
        from tactile_iht.io import synth
        w = BagWriter({str(tmp_path / 'k')!r}, flush_interval_s=1000)
        w.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
        for k in range(400):
            w.write('/clock', synth.clock_cdr(k), {T0} + k)
            if k in (99, 199, 299):
                w.flush()
        os._exit(0)
    """)
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    assert not (tmp_path / "k" / "metadata.yaml").exists()
    bag = read_bag(tmp_path / "k")
    assert bag.partial and any("metadata.yaml is missing" in p for p in bag.problems)
    np.testing.assert_array_equal(bag["/clock"].stamp_ns, np.arange(300))


def test_truncated_file_yields_messages_before_the_cut(tmp_path):
    with BagWriter(tmp_path / "t", flush_interval_s=1000, compression="none") as w:
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for k in range(200):
            w.write("/clock", synth.clock_cdr(k), T0 + k)
            if k == 99:
                w.flush()
    f = tmp_path / "t" / "t_0.mcap"
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * 0.75)])  # inside the second chunk
    bag = read_bag(tmp_path / "t")
    assert bag.partial and any(p.startswith("partial:") for p in bag.problems)
    assert any("metadata.yaml says 200 messages, the files hold 100" in p for p in bag.problems)
    assert len(bag["/clock"]) == 100


def test_flipped_bytes_in_a_chunk_are_caught_by_its_crc(tmp_path):
    with BagWriter(tmp_path / "c", flush_interval_s=1000, compression="none") as w:
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        for k in range(200):
            w.write("/clock", synth.clock_cdr(k), T0 + k)
            if k == 99:
                w.flush()
    f = tmp_path / "c" / "c_0.mcap"
    data = bytearray(f.read_bytes())
    second = data.rfind(synth.clock_cdr(150))  # a payload inside the second chunk
    data[second + 6] ^= 0xFF
    f.write_bytes(bytes(data))
    bag = read_bag(tmp_path / "c")
    assert bag.partial and len(bag["/clock"]) == 100


def test_not_an_mcap_file(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "x_0.mcap").write_bytes(os.urandom(500))
    with pytest.raises(BagCorruptError, match="not an MCAP file"):
        read_bag(tmp_path / "x")
    with pytest.raises(BagCorruptError, match="no .mcap file"):
        (tmp_path / "empty").mkdir()
        read_bag(tmp_path / "empty")
    with pytest.raises(ValueError, match="does not exist"):
        read_bag(tmp_path / "nowhere")


def test_missing_topic_names_what_is_there(tmp_path):
    synth.write_synthetic_bag(tmp_path / "b", duration_s=0.2, topics=[C.TOPIC_JOINT_STATES])
    with pytest.raises(MissingTopicError, match=r"lacks topics \['/object/pose'\].*allegro/joint_states"):
        read_bag(tmp_path / "b", require=[C.TOPIC_OBJECT_POSE])
    bag = read_bag(tmp_path / "b")
    with pytest.raises(MissingTopicError, match="not in the bag"):
        bag.pose()


def test_unknown_and_wrong_types(tmp_path):
    with BagWriter(tmp_path / "u") as w:
        w.add_topic("/custom", "my_msgs/msg/Thing", msgdef="int32 a\n")
        w.add_topic(C.TOPIC_OBJECT_POSE, "std_msgs/msg/String")  # the contract says PoseStamped
        w.write("/custom", b"\x00\x01\x00\x00\x05\x00\x00\x00", T0)
        w.write(C.TOPIC_OBJECT_POSE, b"\x00\x01\x00\x00\x01\x00\x00\x00\x00", T0)
    bag = read_bag(tmp_path / "u")
    assert bag.topics["/custom"].count == 1 and not bag.topics["/custom"].decoded
    assert any("my_msgs/msg/Thing not decoded (not in the ROS 2 Jazzy type store)" in p for p in bag.problems)
    with pytest.raises(UnknownTypeError, match="has type std_msgs/msg/String, expected geometry_msgs/msg/PoseStamped"):
        read_bag(tmp_path / "u", require=[C.TOPIC_OBJECT_POSE])
    with pytest.raises(UnknownTypeError, match="cannot be decoded"):
        read_bag(tmp_path / "u", require=["/custom"])


def test_bad_joint_messages_are_skipped_and_named(tmp_path):
    with BagWriter(tmp_path / "j") as w:
        w.add_topic(C.TOPIC_JOINT_STATES, TOPIC_TYPES[C.TOPIC_JOINT_STATES])
        w.write(C.TOPIC_JOINT_STATES, synth.joint_state_cdr(T0, np.ones(16)), T0)
        # 15 of 16 joints plus an unknown one: the missing joint reads NaN, the unknown one is ignored
        names = list(C.JOINT_NAMES[:15]) + ["joint_99.0"]
        w.write(C.TOPIC_JOINT_STATES, synth.joint_state_cdr(T0 + 1, np.full(16, 2.0), names=names), T0 + 1)
        # 16 names but 3 positions: skipped
        w.write(C.TOPIC_JOINT_STATES, synth.joint_state_cdr(T0 + 2, [1.0, 2.0, 3.0], names=C.JOINT_NAMES), T0 + 2)
    bag = read_bag(tmp_path / "j")
    js = bag.joints()
    assert len(js) == 2
    assert np.isnan(js.position[1, 15]) and js.position[1, 14] == 2.0
    assert any("joint_99.0" in p for p in bag.problems)
    assert any("16 names but 3 position values" in p for p in bag.problems)


def test_writer_refuses_bad_use(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(FileExistsError, match="already exists"):
        BagWriter(tmp_path / "exists")
    with pytest.raises(ValueError, match="compression must be one of"):
        BagWriter(tmp_path / "c1", compression="gzip")
    with BagWriter(tmp_path / "c2") as w:
        with pytest.raises(KeyError, match="call add_topic first"):
            w.write("/nope", b"", 0)
        with pytest.raises(ValueError, match="unknown message type"):
            w.add_topic("/x", "nope_msgs/msg/X")
    with pytest.raises(RuntimeError, match="closed"):
        w.write("/nope", b"", 0)


def test_a_write_interrupted_half_way_leaves_an_unfinished_bag_not_a_lying_one(tmp_path, monkeypatch):
    """A KeyboardInterrupt inside the MCAP writer's chunk finalization (where rclpy's SIGINT
    landed in the recorder): finishing that writer used to write a summary and a metadata.yaml
    counting the lost chunk. Now the writer is broken: writes and close raise BagWriteError, the
    file keeps its summary-less state (readable up to the last complete chunk), no metadata.yaml."""
    import mcap.writer as mw
    real = mw.zstandard

    class Interrupting:
        calls = 0

        @staticmethod
        def compress(data):
            Interrupting.calls += 1
            if Interrupting.calls == 3:   # the third chunk
                raise KeyboardInterrupt
            return real.compress(data)

    monkeypatch.setattr(mw, "zstandard", Interrupting)
    w = BagWriter(tmp_path / "i", flush_interval_s=1000)
    w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    with pytest.raises(KeyboardInterrupt):
        for k in range(400):
            w.write("/clock", synth.clock_cdr(k), T0 + k)
            if k % 100 == 99:
                w.flush()
    assert w.broken and "flush interrupted by KeyboardInterrupt" in w.broken
    with pytest.raises(BagWriteError, match="not finished: a flush interrupted by KeyboardInterrupt"):
        w.write("/clock", synth.clock_cdr(1000), T0 + 1000)
    with pytest.raises(BagWriteError, match="no metadata.yaml"):
        w.close()
    with pytest.raises(BagWriteError):
        w.close()   # every time
    assert not (tmp_path / "i" / "metadata.yaml").exists()
    bag = read_bag(tmp_path / "i")
    assert bag.partial
    np.testing.assert_array_equal(bag["/clock"].stamp_ns, np.arange(200))   # the two complete chunks
    errors = verify_bag(tmp_path / "i")
    assert "i_0.mcap has no MCAP footer and summary (its writer was not finished)" in errors, errors


def test_verify_bag_names_every_disagreement(tmp_path):
    counts = synth.write_synthetic_bag(tmp_path / "ok", duration_s=1.0)
    assert verify_bag(tmp_path / "ok") == []
    # metadata.yaml counting more than the files hold (the sim_graph report: 2326 against 1356)
    synth.write_synthetic_bag(tmp_path / "m", duration_s=1.0)
    meta_path = tmp_path / "m" / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    info["message_count"] += 970
    info["topics_with_message_count"][0]["message_count"] += 970
    meta_path.write_text(yaml.safe_dump(meta, sort_keys=False))
    topic = info["topics_with_message_count"][0]["topic_metadata"]["name"]
    errors = verify_bag(tmp_path / "m")
    assert f"{topic}: metadata.yaml says {counts[topic] + 970} messages, the files hold {counts[topic]}" in errors
    assert any("messages in total" in e for e in errors) and len(errors) == 2
    # a file cut before its summary: the summary is missing and the stream read ends early
    synth.write_synthetic_bag(tmp_path / "t", duration_s=1.0)
    f = tmp_path / "t" / "t_0.mcap"
    f.write_bytes(f.read_bytes()[:-200])
    errors = verify_bag(tmp_path / "t")
    assert any("without a valid footer" in e or "truncated or corrupt" in e for e in errors), errors
    assert any("summary" in e for e in errors), errors


def test_fast_decoders_agree_with_rosbags():
    from tactile_iht.io import cdr
    ts = typestore()
    msgs = [("sensor_msgs/msg/JointState", synth.joint_state_cdr(T0 + 7, np.arange(16.0), np.ones(16))),
            ("sensor_msgs/msg/JointState", synth.joint_state_cdr(T0, np.arange(8.0), names=C.EXTRINSICS_NAMES)),
            ("sensor_msgs/msg/JointState", synth.joint_state_cdr(T0, [], names=[])),
            ("sensor_msgs/msg/JointState", synth.joint_state_cdr(T0, np.arange(16.0), np.ones(16))),
            ("geometry_msgs/msg/PoseStamped", synth.pose_cdr(T0 + 3, (1.0, -2.0, 3.5), (0.1, 0.2, 0.3, 0.9))),
            ("sensor_msgs/msg/PointCloud2", synth.raw_cloud_cdr(T0, np.ones((16, 3)) * 1e-5, np.arange(16.0)))]
    for msgtype, data in msgs:
        fast, ref = cdr.FAST[msgtype](data), ts.deserialize_cdr(data, msgtype)
        assert (fast.header.stamp.sec, fast.header.stamp.nanosec, fast.header.frame_id) == \
            (ref.header.stamp.sec, ref.header.stamp.nanosec, ref.header.frame_id)
        if msgtype.endswith("JointState"):
            assert list(fast.name) == list(ref.name)
            for f in ("position", "velocity", "effort"):
                np.testing.assert_array_equal(getattr(fast, f), getattr(ref, f))
        elif msgtype.endswith("PoseStamped"):
            assert (fast.pose.position.y, fast.pose.orientation.w) == (ref.pose.position.y, ref.pose.orientation.w)
        else:
            assert [(f.name, f.offset, f.datatype, f.count) for f in fast.fields] == \
                [(f.name, f.offset, f.datatype, f.count) for f in ref.fields]
            assert (fast.width, fast.point_step, fast.is_bigendian) == (ref.width, ref.point_step, ref.is_bigendian)
            np.testing.assert_array_equal(fast.data, ref.data)
    with pytest.raises(ValueError, match="not little-endian CDR"):
        cdr.joint_state(b"\x00\x00\x00\x00" + b"\x00" * 40)
