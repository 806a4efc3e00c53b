"""The ReSkin driver logic against the pty board emulator: each injected fault produces its
behaviour within its bound, and the test measures the bound."""
import os
import threading
import time

import numpy as np
import pytest

from tactile_iht.hw.reskin_device import ReskinConfig, ReskinDevice, SerialSource
from tactile_iht.hw.reskin_emulator import ReskinEmulator


class Rig:
    def __init__(self, tmp_path, chips=16, dev_chips=None, fmt="binary", source=None, **cfg):
        self.link = str(tmp_path / "reskin0")
        self.emu = ReskinEmulator(chips, fmt, 78.0, source=source, link=self.link).start()
        self.readings, self.lock = [], threading.Lock()
        self.logs = []
        kw = dict(port=self.link, format=fmt, num_chips=dev_chips or chips, stale_timeout_s=0.1,
                  reconnect_min_s=0.05, reconnect_max_s=0.2, baseline_samples=5)
        kw.update(cfg)
        self.cfg = ReskinConfig(**kw)
        self.dev = ReskinDevice(self.cfg, self._on, log=lambda lvl, m: self.logs.append(m))
        self.dev.start()

    def _on(self, r):
        with self.lock:
            self.readings.append((time.monotonic(), r))

    def wait(self, cond, timeout):
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if cond():
                return time.monotonic() - t0
            time.sleep(0.002)
        raise AssertionError(f"condition not met within {timeout} s; logs: {self.logs[-3:]}")

    def count(self):
        with self.lock:
            return len(self.readings)

    def close(self):
        self.dev.stop()
        self.emu.stop()


@pytest.fixture
def rig(tmp_path):
    made = []

    def make(**kw):
        r = Rig(tmp_path, **kw)
        made.append(r)
        return r
    yield make
    for r in made:
        r.close()


def constant_source(field_t, temp=30.0, chips=16, step=None):
    rng = np.random.default_rng(0)

    def src(t):
        # 0.1 nT of noise: frames differ (identical frames are duplicates) but stay "constant"
        f = np.tile(field_t, (chips, 1)).astype(float) + 1e-10 * rng.standard_normal((chips, 3))
        if step and t >= step[0]:
            f[:, 0] += step[1]
        return f, np.full(chips, temp)
    return src


def test_baseline_subtracted_and_rezero(rig):
    r = rig(source=constant_source([100e-6, -50e-6, -400e-6], step=(1.0, 50e-6)))
    r.wait(lambda: r.count() > 5, 2.0)
    np.testing.assert_allclose(r.readings[-1][1].field_t, 0.0, atol=2e-9)
    r.wait(lambda: r.readings[-1][1].field_t[0, 0] > 40e-6, 2.0)
    np.testing.assert_allclose(r.readings[-1][1].field_t[:, 0], 50e-6, atol=2e-9)
    n = r.count()
    r.dev.rezero()
    t = r.wait(lambda: r.count() > n + 1, 1.0)
    np.testing.assert_allclose(r.readings[-1][1].field_t, 0.0, atol=2e-9)
    assert t >= 4 / 78.0     # K = 5 samples went into the new baseline first


def test_rate_and_stamps(rig):
    r = rig()
    r.wait(lambda: r.count() >= 60, 3.0)
    st = np.array([x[1].stamp for x in r.readings])
    # Read-time stamps: on a loaded machine frames arrive in bursts, so the per-frame spacing is
    # not 1/78 s but the mean over the run is (the board's rate).
    assert (st[-1] - st[0]) / (len(st) - 1) == pytest.approx(1 / 78.0, rel=0.15)
    assert np.all(np.diff(st) >= 0)
    assert [x[1].seq for x in r.readings] == list(range(1, len(r.readings) + 1))


def test_stall_is_reported_stale_within_timeout_and_recovers(rig):
    r = rig()
    r.wait(lambda: r.count() > 10, 2.0)
    t0 = time.monotonic()
    r.emu.inject("stall", 0.6)
    dt_stale = r.wait(lambda: r.dev.status().stale, 1.0)
    n_stale = r.count()
    # bound: stale_timeout_s + one read timeout + one frame period (+ scheduling slack)
    assert dt_stale <= 0.1 + 0.005 + 1 / 78 + 0.05, dt_stale
    time.sleep(0.3)
    assert r.count() <= n_stale + 1           # nothing republished while stale
    r.wait(lambda: r.count() > n_stale + 1, 2.0)
    recovery = r.readings[n_stale + 1][0] - (t0 + 0.6)
    # bound: largest back-off + one stale timeout + K baseline frames (+ slack)
    assert recovery <= 0.2 + 0.1 + 5 / 78 + 0.15, recovery
    assert r.dev.status().stale_events >= 1


def test_unplug_replug_recovers_without_restart(rig):
    r = rig()
    r.wait(lambda: r.count() > 10, 2.0)
    t0 = time.monotonic()
    r.emu.inject("unplug", 0.5)
    r.wait(lambda: not r.dev.status().connected, 0.5)
    n = r.count()
    r.wait(lambda: r.count() > n + 1, 3.0)
    recovery = r.readings[n][0] - (t0 + 0.5)
    assert recovery <= 0.2 + 5 / 78 + 0.15, recovery
    s = r.dev.status()
    assert s.connected and s.reconnects >= 1 and not s.stale


def test_garbage_drop_nan_cost_one_frame_each(rig):
    r = rig()
    r.wait(lambda: r.count() > 10, 2.0)
    for kind, arg in (("garbage", 300), ("drop", 5), ("nan", 0)):
        w0, n0 = r.emu.frames_written, r.count()
        r.emu.inject(kind, arg)
        time.sleep(0.25)
        lost = (r.emu.frames_written - w0) - (r.count() - n0)
        assert 0 <= lost <= 2, (kind, lost)
    s = r.dev.status()
    assert s.bad_frames >= 1 and s.garbage_bytes >= 300 and not s.stale


def test_duplicates_are_counted_and_not_delivered(rig):
    r = rig()
    r.wait(lambda: r.count() > 10, 2.0)
    w0, n0 = r.emu.frames_written, r.count()
    r.emu.inject("duplicate", 3)
    time.sleep(0.2)
    assert r.dev.status().duplicates == 3
    assert (r.emu.frames_written - w0) - (r.count() - n0) == 3


def test_implausible_temperature_frames_are_rejected(rig):
    r = rig()
    r.wait(lambda: r.count() > 10, 2.0)
    r.emu.inject("overtemp", 120.0)
    time.sleep(0.5)
    assert all(np.all(x[1].temperature_c < 85.0) for x in r.readings)
    assert r.dev.status().bad_frames >= 10


def test_text_format_stream(rig):
    r = rig(fmt="text", chips=5)
    r.wait(lambda: r.count() > 10, 2.0)
    assert r.readings[-1][1].field_t.shape == (5, 3)


def test_wrong_chip_count_names_the_parameter(rig):
    r = rig(chips=5, dev_chips=16, stale_timeout_s=2.0)
    r.wait(lambda: bool(r.dev.status().config_error), 3.0)
    msg = r.dev.status().config_error
    assert "num_chips=16" in msg and "5 chips" in msg and r.count() == 0


def test_exclusive_open_and_missing_port(tmp_path):
    emu = ReskinEmulator(link=str(tmp_path / "p")).start()
    try:
        a = SerialSource(emu.port)
        a.open()
        with pytest.raises(OSError, match="parameter port"):
            SerialSource(emu.port).open()
        a.close()
    finally:
        emu.stop()
    with pytest.raises(OSError, match="parameter port"):
        SerialSource(str(tmp_path / "missing")).open()


@pytest.mark.parametrize("kw,name", [({"format": "hex"}, "format"), ({"num_chips": 0}, "num_chips"),
                                     ({"stale_timeout_s": 0.0}, "stale_timeout_s"),
                                     ({"reconnect_max_s": 0.01}, "reconnect_max_s"), ({"port": ""}, "port")])
def test_bad_config_names_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        ReskinConfig(**kw)


def test_replayed_bytes_through_the_driver():
    """The third transport: recorded bytes (here: 40 frames with garbage between) replayed."""
    from tactile_iht.hw.reskin_device import ReplaySource
    from tactile_iht.hw.reskin_serial import encode_binary
    rng = np.random.default_rng(2)
    frames = [encode_binary(rng.normal(0, 100, (16, 3)), np.full(16, 30.0)) for _ in range(40)]
    data = b"".join(f + (b"\xaa\r\n" if k % 7 == 3 else b"") for k, f in enumerate(frames))
    got = []
    cfg = ReskinConfig(port="replay", baseline_samples=5, stale_timeout_s=5.0)
    dev = ReskinDevice(cfg, got.append, source_factory=lambda: ReplaySource(data, chunk=100, bytes_per_s=50_000))
    dev.start()
    t0 = time.monotonic()
    while len(got) < 35 and time.monotonic() - t0 < 3.0:
        time.sleep(0.01)
    dev.stop()
    assert len(got) == 35                    # 40 frames - 5 baseline frames, none lost to the garbage
    assert dev.status().garbage_bytes >= 3 * 5


def test_simulated_skin_through_the_wire_gives_the_skin_models_signs(rig):
    """Field model -> emulated board -> pty -> driver (baseline removed) -> binarizer: a shear and
    press step from rest comes out as the skin model's thresholded signs (float32 on the wire)."""
    from tactile_iht.hw.reskin_emulator import field_model_source
    from tactile_iht.tactile.binarizer import Binarizer
    from tactile_iht.tactile.field_model import FieldModel, FieldModelConfig
    from tactile_iht.tactile.skin import threshold
    S = np.zeros((16, 3))
    S[:6] = [0.03, -0.02, 0.05]          # shear +x -y, pressed
    S[6:9] = [0.004, 0.0, 0.004]         # below eps: nothing
    t_step = 1.5
    # 0.1 nT of noise so that frames at rest are not exact duplicates (which the driver drops)
    fm = FieldModel(FieldModelConfig(noise_t=[1e-10, 1e-10, 1e-10]), seed=4)
    r = rig(source=field_model_source(fm, lambda t: S if t >= t_step else np.zeros((16, 3))))
    r.wait(lambda: r.count() > 200, 5.0)
    b = Binarizer()
    outs = [o for o in (b.update(x.field_t) for _, x in r.readings) if o is not None]
    seen = np.zeros((16, 3), dtype=int)
    for o in outs:
        seen = np.where(o != 0, o, seen)
    np.testing.assert_array_equal(seen, threshold(S))
