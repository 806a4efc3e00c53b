"""The ReSkin driver logic against the pty board emulator: each injected fault produces its
behaviour within its bound, and the test measures the bound. Tests marked "shipped defaults" run
the driver with ReskinConfig's defaults (stale 0.1 s, back-off 0.05..2.0 s, K = 20); the older
ones use a shorter back-off and K to keep the suite short."""
import os
import threading
import time

import numpy as np
import pytest

from tactile_iht.hw.reskin_device import ReskinConfig, ReskinDevice, SerialSource, status_summary
from tactile_iht.hw.reskin_emulator import ReskinEmulator

UT = 1e-6


class Rig:
    def __init__(self, tmp_path, chips=16, dev_chips=None, fmt="binary", source=None, defaults=False,
                 open_midline=0, **cfg):
        self.link = str(tmp_path / "reskin0")
        self.emu = ReskinEmulator(chips, fmt, 78.0, source=source, link=self.link, open_midline=open_midline).start()
        self.readings, self.lock = [], threading.Lock()
        self.logs = []
        kw = dict(port=self.link, format=fmt, num_chips=dev_chips or chips)
        if not defaults:
            kw.update(stale_timeout_s=0.1, reconnect_min_s=0.05, reconnect_max_s=0.2, baseline_samples=5)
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
    assert r.dev.status().baseline.startswith("~/rezero")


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
    print(f"stall 0.6 s: stale after {dt_stale:.3f} s, data again {recovery:.3f} s after its end")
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
    print(f"unplug 0.5 s: data again {recovery:.3f} s after the replug")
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
        print(f"{kind} {arg}: {lost} frame(s) lost")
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
    r.emu.inject("overtemp", 200.0)      # above temp_plausible_c (150): garbage, not a hot chip
    time.sleep(0.5)
    assert all(np.all(x[1].temperature_c < 85.0) for x in r.readings)
    s = r.dev.status()
    assert s.bad_frames >= 10 and not s.over_temperature


def test_text_format_stream(rig):
    r = rig(fmt="text", chips=5)
    r.wait(lambda: r.count() > 10, 2.0)
    assert r.readings[-1][1].field_t.shape == (5, 3)


def test_wrong_chip_count_names_the_parameter(rig):
    r = rig(chips=5, dev_chips=16, stale_timeout_s=2.0)
    t = r.wait(lambda: bool(r.dev.status().config_error), 3.0)
    print(f"wrong chip count named after {t:.3f} s")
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
                                     ({"reconnect_max_s": 0.01}, "reconnect_max_s"), ({"port": ""}, "port"),
                                     ({"baudrate": -1}, "baudrate"), ({"baudrate": 115201}, "baudrate"),
                                     ({"rest_tolerance_ut": 0.0}, "rest_tolerance_ut"),
                                     ({"rest_std_ut": float("nan")}, "rest_std_ut"),
                                     ({"temp_max_c": 160.0}, "temp_plausible_c")])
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


# ------------------------------------------------------------------------------------------
# Field faults (issue 18), shipped defaults.
def noisy_source(first_ut=(150.0, -50.0, -400.0), chips=16, noise_ut=0.05, contact=None):
    """A constant field (chip 0 = `first_ut`, the others fixed values) plus `noise_ut` white noise,
    so that frames differ also in 2-decimal text; `contact` (a dict) adds its "field" (N, 3) tesla
    while its "on" is true."""
    rng = np.random.default_rng(3)
    base = np.column_stack([np.linspace(120, 180, chips), np.linspace(-60, 60, chips), np.full(chips, -400.0)]) * UT
    base[0] = np.asarray(first_ut) * UT

    def src(t):
        f = base + noise_ut * UT * rng.standard_normal(base.shape)
        if contact and contact["on"]:
            f = f + contact["field"]
        return f, np.full(chips, 30.0)
    return src


@pytest.mark.parametrize("fmt", ["text", "binary"])
def test_port_opened_mid_line_leaves_no_baseline_offset(rig, fmt):
    """Shipped defaults. Each host open starts inside the first number of a line (the board keeps
    sending while the port is closed); "0.03" from "150.03" used to be a valid frame, and in the
    baseline average (K = 20) it left +7.5 uT on chip 0's x at start and after each reconnect."""
    r = rig(fmt=fmt, source=noisy_source(), defaults=True, open_midline=2)
    r.wait(lambda: r.count() > 20, 5.0)
    with r.lock:
        f = np.array([x.field_t for _, x in r.readings])
    assert np.abs(f).max() < 0.5 * UT, np.abs(f).max() / UT          # noise 0.05 uT, no offset
    opens = r.emu.host_opens
    assert opens >= 1                                                  # the fault was injected
    r.emu.inject("unplug", 0.5)
    r.wait(lambda: not r.dev.status().connected, 1.0)
    n = r.count()
    r.wait(lambda: r.count() > n + 25, 5.0)      # > K after the reconnect: its baseline decided
    assert r.emu.host_opens > opens
    with r.lock:
        f = np.array([x.field_t for _, x in r.readings[n:]])
    assert np.abs(f).max() < 0.5 * UT, np.abs(f).max() / UT
    s = r.dev.status()
    assert s.rezeroed_at_reconnect == 1 and s.baseline.startswith("re-zeroed"), s.baseline   # at rest


def test_replug_and_later_stall_recover_within_bounds(rig):
    """Shipped defaults. Unplug 1 s, replug: data again within reconnect_min_s (the missing path is
    polled) plus a frame; a later 0.5 s stall costs < 1 s of data, because the back-off restarts
    at reconnect_min_s after a good connection (it used to stay at 1.6 s: 1.9 s lost) and the
    previous baseline serves at once (no K-frame pause)."""
    r = rig(defaults=True)
    r.wait(lambda: r.count() > 10, 5.0)
    r.emu.inject("unplug", 1.0)
    t_replug = time.monotonic() + 1.0
    r.wait(lambda: not r.dev.status().connected, 1.0)
    n = r.count()
    r.wait(lambda: r.count() > n, 5.0)
    replug_to_data = r.readings[n][0] - t_replug
    time.sleep(0.5)
    n = r.count()
    t_stall = time.monotonic()
    r.emu.inject("stall", 0.5)
    r.wait(lambda: r.count() > n and r.readings[-1][0] > t_stall + 0.5, 5.0)
    with r.lock:
        ts = np.array([t for t, _ in r.readings])
    lost = np.diff(ts[n - 1:]).max()      # the gap around the stall, s (the stall itself 0.5 s)
    print(f"replug -> data {replug_to_data:.3f} s; 0.5 s stall -> {lost:.3f} s without data")
    assert replug_to_data <= 0.05 + 1 / 78 + 0.25, replug_to_data
    assert lost < 1.0, lost
    assert r.dev.status().stale_events >= 1


def test_over_temperature_is_reported_not_stale(rig):
    """Shipped defaults. 1 s of 120 deg C frames (above temp_max_c 85, below temp_plausible_c 150):
    over-temperature within a frame, never stale, no reopen; hot frames not delivered; data again
    within a frame of the end."""
    r = rig(defaults=True)
    r.wait(lambda: r.count() > 10, 5.0)
    reconnects = r.dev.status().reconnects
    t0 = time.monotonic()
    r.emu.inject("overtemp", 120.0)
    t_hot = None
    stale_seen = False
    while time.monotonic() - t0 < 1.3:
        s = r.dev.status()
        stale_seen |= s.stale
        if t_hot is None and s.over_temperature:
            t_hot = time.monotonic() - t0
            level, msg = status_summary(s)
            assert level == "ERROR" and "over-temperature" in msg and "120.0" in msg, msg
        time.sleep(0.002)
    s = r.dev.status()
    with r.lock:
        after = [t for t, _ in r.readings if t > t0 + 1.0]
        hot_delivered = [x for _, x in r.readings if np.any(x.temperature_c > 85.0)]
    print(f"over-temperature reported {t_hot} s after the first hot frame was due; data again "
          f"{after[0] - (t0 + 1.0) if after else None} s after the end; {s.overtemp_frames} hot frames")
    assert t_hot is not None and t_hot <= 1 / 78 + 0.1, t_hot
    assert not stale_seen and s.reconnects == reconnects and not s.over_temperature
    assert not hot_delivered and 60 <= s.overtemp_frames <= 90
    assert after and after[0] - (t0 + 1.0) <= 1 / 78 + 0.15


def test_reconnect_during_contact_keeps_the_baseline(rig):
    """Shipped defaults. A contact (+20 uT x, +15 uT z on 6 chips) present across an unplug/replug
    is not folded into the baseline: readings still show it after the reconnect and return to 0
    on release (re-zeroing used to make them 0 during the contact and -20 uT after it)."""
    contact = {"on": False, "field": np.zeros((16, 3))}
    contact["field"][:6] = [20 * UT, 0.0, 15 * UT]
    r = rig(source=noisy_source(contact=contact), defaults=True)
    r.wait(lambda: r.count() > 10, 5.0)
    contact["on"] = True
    r.wait(lambda: r.readings[-1][1].field_t[0, 0] > 15 * UT, 2.0)
    r.emu.inject("unplug", 0.5)
    r.wait(lambda: not r.dev.status().connected, 1.0)
    n = r.count()
    r.wait(lambda: r.count() > n + 25, 5.0)      # > K after the reconnect: its baseline decided
    np.testing.assert_allclose(r.readings[-1][1].field_t, contact["field"], atol=0.5 * UT)
    s = r.dev.status()
    assert s.baseline_kept == 1 and s.baseline.startswith("kept"), s.baseline
    contact["on"] = False
    r.wait(lambda: abs(r.readings[-1][1].field_t[0, 0]) < 5 * UT, 2.0)
    n = r.count()
    r.wait(lambda: r.count() > n + 5, 2.0)
    np.testing.assert_allclose(r.readings[-1][1].field_t, 0.0, atol=0.5 * UT)


def test_open_error_is_reported_and_retried(tmp_path):
    """A value pyserial refuses at open (baudrate -1, which the config validator would reject) or
    any other open failure: reported in the status, retried with back-off; the reader thread stays
    alive (it used to die with a traceback, leaving a node that publishes nothing)."""
    emu = ReskinEmulator(link=str(tmp_path / "p")).start()
    calls = []

    def boom():
        calls.append(1)
        raise RuntimeError("something unexpected")
    try:
        for factory, text in ((lambda: SerialSource(emu.port, -1), "baudrate=-1"), (boom, "RuntimeError")):
            dev = ReskinDevice(ReskinConfig(port=emu.port), lambda x: None, source_factory=factory)
            dev.start()
            t0 = time.monotonic()
            while dev.status().open_failures < 3 and time.monotonic() - t0 < 3.0:
                time.sleep(0.01)
            s = dev.status()
            dev.stop()
            print(f"{text}: {s.open_failures} open failures reported within {time.monotonic() - t0:.3f} s")
            assert s.reader_alive and s.open_failures >= 3 and text in s.last_error, s
            level, msg = status_summary(s)
            assert level == "ERROR" and text in msg
    finally:
        emu.stop()
