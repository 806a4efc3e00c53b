"""The two-buffer binarizer against a direct transcription of the paper's rule (full arrays, no
ring buffers), and the places where it differs from the release on purpose."""
import numpy as np
import pytest

from tactile_iht.tactile.binarizer import Binarizer, BinarizerConfig, mag_to_pad, pad_to_mag, step_response_peak


def reference(raw, cfg):
    """Direct transcription: streaming smoother, then current (mean of last C) - history (mean of
    the H before). raw: (T, n, 3) pad frame. Returns d (T, n, 3) with NaN before T >= H + C."""
    T = raw.shape[0]
    f = np.zeros_like(raw)
    for j in range(T):
        if j < cfg.window:
            f[j] = raw[j]
        else:
            f[j] = cfg.alpha * f[j - cfg.window:j].mean(0) + (1 - cfg.alpha) * raw[j - cfg.window:j].mean(0)
    d = np.full_like(raw, np.nan)
    L = cfg.history + cfg.current
    for j in range(L - 1, T):
        win = f[j - L + 1:j + 1]
        d[j] = win[-cfg.current:].mean(0) - win[:cfg.history].mean(0)
    return d


def signs_of(d, thr):
    s = np.where(d > thr, 1, np.where(d < -thr, -1, 0))
    s[..., 2] = np.abs(s[..., 2])
    return s


def test_matches_reference_on_random_walk():
    cfg = BinarizerConfig()
    rng = np.random.default_rng(0)
    raw = np.cumsum(rng.normal(0, 0.4e-6, (300, 16, 3)), axis=0)
    b = Binarizer(cfg)
    out = [b.update(x) for x in raw]
    d = reference(raw, cfg)
    L = cfg.history + cfg.current
    assert all(o is None for o in out[:L - 1])
    got = np.array(out[L - 1:])
    expect = signs_of(d[L - 1:], np.asarray(cfg.thresholds))
    np.testing.assert_array_equal(got, expect)
    assert np.abs(got).sum() > 100          # the walk does cross the thresholds


def test_current_is_the_mean_of_the_last_ten_not_one_sample():
    # alpha 0, window 1: f_j = raw_{j-1}. History all zero; of the current ten filtered values only
    # the oldest is 10 x threshold, so the mean is exactly the threshold -> 0 (the release's single
    # sample f[-10] would say +1).
    cfg = BinarizerConfig(alpha=0.0, window=1)
    thr = cfg.thresholds[0]
    raw = np.zeros((61, 16, 3))
    raw[50, :, 0] = 10 * thr * 0.999
    b = Binarizer(cfg)
    outs = [b.update(x) for x in raw]
    assert outs[-1][0, 0] == 0
    d = reference(raw, cfg)
    assert d[-1, 0, 0] == pytest.approx(0.999 * thr)


def test_z_any_change_is_one_and_shear_keeps_sign():
    cfg = BinarizerConfig()
    b = Binarizer(cfg)
    step = np.zeros((16, 3))
    step[:8] = [-5e-6, 5e-6, -5e-6]      # first half: shear -x +y, z decreases
    step[8:] = [5e-6, -5e-6, 5e-6]       # second half: +x -y, z increases
    out = None
    for j in range(90):
        o = b.update(step if j >= 60 else np.zeros((16, 3)))
        out = o if o is not None else out
    np.testing.assert_array_equal(out[:8], np.tile([-1, 1, 1], (8, 1)))
    np.testing.assert_array_equal(out[8:], np.tile([1, -1, 1], (8, 1)))


def test_sustained_contact_decays_to_zero():
    b = Binarizer()
    step = np.full((16, 3), 5e-6)
    outs = [b.update(step if j >= 60 else np.zeros((16, 3))) for j in range(200)]
    assert np.all(outs[100] == 1) and np.all(outs[-1] == 0)


def test_axis_mapping_permutes_and_signs():
    cfg = BinarizerConfig(axis_perm=[1, 0, 2], axis_sign=[-1, 1, 1])
    v = np.array([[1.0, 2.0, 3.0]])
    np.testing.assert_array_equal(mag_to_pad(v, cfg.axis_perm, cfg.axis_sign), [[-2.0, 1.0, 3.0]])
    np.testing.assert_array_equal(pad_to_mag(mag_to_pad(v, cfg.axis_perm, cfg.axis_sign), cfg.axis_perm,
                                             cfg.axis_sign), v)
    b = Binarizer(cfg)
    mag_step = np.zeros((16, 3)); mag_step[:, 1] = 5e-6       # magnetometer +y
    out = None
    for j in range(80):
        o = b.update(mag_step if j >= 60 else np.zeros((16, 3)))
        out = o if o is not None else out
    assert np.all(out[:, 0] == -1) and np.all(out[:, 1] == 0)   # -> pad -x


def test_step_response_peak_matches_reference():
    cfg = BinarizerConfig(num_taxels=1)
    raw = np.zeros((400, 1, 3)); raw[100:] = 1.0
    assert step_response_peak(cfg) == pytest.approx(np.nanmax(reference(raw, cfg)[:, 0, 0]), rel=1e-9)


@pytest.mark.parametrize("kw,name", [({"thresholds": [1e-6, 0.0, 1e-6]}, "thresholds"),
                                     ({"axis_perm": [0, 0, 2]}, "axis_perm"),
                                     ({"axis_sign": [1, 2, 1]}, "axis_sign"),
                                     ({"alpha": 1.0}, "alpha"), ({"history": 0}, "history")])
def test_bad_config_names_the_parameter(kw, name):
    with pytest.raises(ValueError, match=name):
        BinarizerConfig(**kw)


def test_bad_sample_shape():
    with pytest.raises(ValueError, match=r"\(16, 3\)"):
        Binarizer().update(np.zeros((5, 3)))
