"""ReSkin serial codecs against frames built byte by byte (float32 little-endian written out by
hand), and the streaming parser's resynchronization, validation and duplicate detection."""
import numpy as np
import pytest

from tactile_iht.hw.reskin_serial import (FrameError, FrameLimits, StreamParser, decode_binary, decode_text,
                                          detect_num_chips, encode_binary, encode_text, frame_length)

# float32 LE by hand: 25.0 = 00 00 C8 41, 1.0 = 00 00 80 3F, -2.5 = 00 00 20 C0, 100.0 = 00 00 C8 42,
# 30.0 = 00 00 F0 41, 0.5 = 00 00 00 3F
F25, F1, FM25, F100, F30, F05 = (bytes.fromhex(h) for h in ("0000C841", "0000803F", "000020C0", "0000C842",
                                                             "0000F041", "0000003F"))
CHIP_A = F25 + F1 + FM25 + F100          # t=25, x=1, y=-2.5, z=100
CHIP_B = F30 + F05 + F1 + FM25           # t=30, x=0.5, y=1, z=-2.5


def test_binary_frame_two_chips_from_bytes():
    frame = CHIP_A + CHIP_B + b"\r\n"
    assert len(frame) == frame_length(2) == 34
    s = decode_binary(frame, 2)
    np.testing.assert_allclose(s.temperature_c, [25.0, 30.0])
    # uT on the wire -> tesla in the sample
    np.testing.assert_allclose(s.field_t, np.array([[1.0, -2.5, 100.0], [0.5, 1.0, -2.5]]) * 1e-6)


def test_frame_lengths_of_the_boards():
    assert frame_length(16) == 258 and frame_length(5) == 82


def test_encode_binary_matches_hand_bytes_and_round_trips():
    b = encode_binary(np.array([[1.0, -2.5, 100.0], [0.5, 1.0, -2.5]]), np.array([25.0, 30.0]))
    assert b == CHIP_A + CHIP_B + b"\r\n"
    rng = np.random.default_rng(0)
    f, t = rng.uniform(-3000, 3000, (16, 3)), rng.uniform(20, 40, 16)
    s = decode_binary(encode_binary(f, t), 16)
    np.testing.assert_allclose(s.field_t, f.astype(np.float32) * 1e-6, rtol=1e-6)


def test_text_frame_order_is_xyzt():
    line = b"1.00\t-2.50\t100.00\t25.00\t0.50\t1.00\t-2.50\t30.00\t\r\n"
    s = decode_text(line, 2)
    np.testing.assert_allclose(s.temperature_c, [25.0, 30.0])
    np.testing.assert_allclose(s.field_t[0], np.array([1.0, -2.5, 100.0]) * 1e-6)
    assert encode_text(np.array([[1.0, -2.5, 100.0], [0.5, 1.0, -2.5]]), np.array([25.0, 30.0])) == line


@pytest.mark.parametrize("frame,why", [
    (CHIP_A + CHIP_B + b"\n\r", "CRLF"),
    (CHIP_A + b"\r\n", "bytes"),
    (CHIP_A + F25 + bytes.fromhex("0000C07F") + F1 + F1 + b"\r\n", "non-finite"),        # NaN x
    (CHIP_A + F25 + bytes.fromhex("00409C46") + F1 + F1 + b"\r\n", "Bx"),                 # x = 20000 uT
    (CHIP_A + bytes.fromhex("00004843") + F1 + F1 + F1 + b"\r\n", "temperature"),         # t = 200 C
])
def test_binary_validation_names_the_check(frame, why):
    with pytest.raises(FrameError, match=why):
        decode_binary(frame, 2)


def test_text_validation():
    with pytest.raises(FrameError, match="values"):
        decode_text(b"1.00\t2.00\t3.00\t\r\n", 2)
    with pytest.raises(FrameError, match="unparsable"):
        decode_text(b"1.00\tx\t3.00\t25.0\t\r\n", 1)


def _stream(n_frames, chips=16, seed=0):
    rng = np.random.default_rng(seed)
    fr = [(rng.uniform(-500, 500, (chips, 3)), rng.uniform(25, 35, chips)) for _ in range(n_frames)]
    return fr, [encode_binary(f, t) for f, t in fr]


def test_parser_resyncs_after_garbage_and_dropped_bytes():
    fr, enc = _stream(6)
    data = b"\x13\r\n\xff" * 7 + enc[0] + enc[1][:100] + enc[1][101:] + enc[2] + b"\r\n\r\n" + enc[3] + enc[4] + enc[5]
    p = StreamParser(16)
    out = []
    for k in range(0, len(data), 37):          # arbitrary chunking
        out += p.feed(data[k:k + 37])
    got = [s.field_t for s, _ in out]
    # frame 1 lost one byte: it is skipped; every other frame comes through intact and in order
    assert len(got) == 5
    for g, k in zip(got, [0, 2, 3, 4, 5]):
        np.testing.assert_allclose(g, fr[k][0].astype(np.float32) * 1e-6, rtol=1e-6)
    assert p.stats.garbage_bytes > 0


def test_parser_rejects_window_ending_in_crlf_inside_floats():
    # A chip whose float bytes contain CRLF; a misaligned window ending there must not pass.
    f = np.zeros((16, 3)); t = np.full(16, 25.0)
    f[3, 1] = np.frombuffer(b"\x0d\x0a\x80\x3f", "<f4")[0]     # 1.0000...: contains CRLF
    good = encode_binary(f, t)
    assert b"\r\n" in good[:-2]
    p = StreamParser(16)
    out = p.feed(b"\x00" * 11 + good + good[:50])
    assert len(out) == 1
    np.testing.assert_allclose(out[0][0].field_t, f.astype(np.float32) * 1e-6)


def test_parser_flags_duplicates():
    _, enc = _stream(2)
    p = StreamParser(16)
    flags = [d for _, d in p.feed(enc[0] + enc[0] + enc[1])]
    assert flags == [False, True, False] and p.stats.duplicates == 1


def test_text_parser_drops_bad_lines():
    p = StreamParser(2, fmt="text")
    good = encode_text(np.ones((2, 3)), np.array([25.0, 26.0]))
    # (a leading line end: the bytes before the first one are the start-of-stream rule's, below)
    out = p.feed(b"\r\n" + b"garbage\tline\r\n" + good + b"1.0\t2.0\r\n" + good)
    assert len(out) == 2 and p.stats.bad_frames == 2


def test_detect_num_chips_names_the_stream():
    _, enc = _stream(8, chips=5)
    data = b"".join(enc)
    assert detect_num_chips(data, "binary") == 5
    assert StreamParser(16).feed(data) == []


def test_limits_are_validated():
    with pytest.raises(ValueError, match="temp_min_c"):
        FrameLimits(temp_min_c=160.0)
    with pytest.raises(ValueError, match="num_chips"):
        StreamParser(0)


def test_stream_opened_inside_the_first_number_is_dropped_until_the_line_end():
    """Port opened mid-line: the tail "0.00<TAB>..." of a line whose first value is 150.00 has the
    right number of values; it must not come out as a frame with Bx = 0, neither at the start nor
    after a reset (reconnect). The first line end resynchronizes."""
    line = encode_text(np.array([[150.0, -50.0, -400.0], [120.0, 30.0, -380.0]]), np.array([30.0, 31.0]))
    assert line.startswith(b"150.00\t")
    p = StreamParser(2, fmt="text")
    for _ in range(2):
        out = p.feed(line[2:] + line + line)
        assert len(out) == 2, out
        for smp, _ in out:
            np.testing.assert_allclose(smp.field_t[0], np.array([150.0, -50.0, -400.0]) * 1e-6)
        p.reset()
    assert p.stats.bad_frames == 0 and p.stats.garbage_bytes == 2 * (len(line) - 2)
    # split across reads: the partial line is still dropped, and only once
    p = StreamParser(2, fmt="text")
    assert p.feed(line[3:10]) == [] and p.feed(line[10:]) == []
    assert len(p.feed(line)) == 1
    # binary: a frame's tail is shorter than a frame, so it is never accepted
    b = encode_binary(np.array([[150.0, -50.0, -400.0], [120.0, 30.0, -380.0]]), np.array([30.0, 31.0]))
    pb = StreamParser(2)
    assert len(pb.feed(b[2:] + b + b)) == 2
