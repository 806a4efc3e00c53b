"""The field model's calibration: under clean conditions the binarizer turns its field into the
signs the skin model's thresholded output gives, for steps from rest (scripted S sequences)."""
import numpy as np
import pytest

from tactile_iht.tactile.binarizer import Binarizer, BinarizerConfig
from tactile_iht.tactile.field_model import FieldModel, FieldModelConfig, calibrated_gain
from tactile_iht.tactile.skin import threshold

EPS = 1e-2


def run(fm, b, seq):
    outs = []
    for s in seq:
        field, _ = fm.sample(s, with_baseline=True)
        outs.append(b.update(field))
    return outs


def clean(**kw):
    return FieldModelConfig(noise_t=[0.0, 0.0, 0.0], **kw)


@pytest.mark.parametrize("mapping", [([0, 1, 2], [1, 1, 1]), ([1, 0, 2], [-1, 1, -1])])
def test_step_from_rest_gives_the_skin_models_signs(mapping):
    bcfg = BinarizerConfig(axis_perm=mapping[0], axis_sign=mapping[1])
    fm = FieldModel(clean(binarizer=bcfg), seed=3)
    rng = np.random.default_rng(1)
    # per element: well above eps (either sign) or well below eps
    mag = np.where(rng.random((16, 3)) < 0.6, rng.uniform(1.1, 5.0, (16, 3)), rng.uniform(0.0, 0.9, (16, 3))) * EPS
    S = mag * rng.choice([-1.0, 1.0], (16, 3))
    S[:, 2] = np.abs(S[:, 2])
    expect = threshold(S, EPS)
    seq = [np.zeros((16, 3))] * 80 + [S] * 80
    outs = np.array([o for o in run(fm, Binarizer(bcfg), seq)[79:]])
    # every element shows exactly the skin model's sign at some point after the step, never another
    for k in range(16):
        for a in range(3):
            seen = set(outs[:, k, a].tolist()) - {0}
            assert seen == ({int(expect[k, a])} if expect[k, a] else set()), (k, a, S[k, a], seen)


def test_a_step_of_exactly_eps_reaches_the_threshold():
    bcfg = BinarizerConfig(num_taxels=1)
    fm = FieldModel(clean(binarizer=bcfg, num_taxels=1), seed=0)
    b = Binarizer(bcfg)
    peak = np.zeros(3)
    for j in range(200):
        b.update(fm.sample(np.full((1, 3), EPS if j >= 80 else 0.0))[0])
        if b.ready:
            peak = np.maximum(peak, b.change()[0])
    np.testing.assert_allclose(peak, bcfg.thresholds, rtol=1e-9)
    np.testing.assert_allclose(calibrated_gain(bcfg) * EPS * 0.7842813, bcfg.thresholds, rtol=1e-5)


def test_baseline_and_temperature():
    fm = FieldModel(clean(), seed=5)
    S = np.zeros((16, 3)); S[2] = [0.02, -0.01, 0.05]
    with_b, temp = fm.sample(S, with_baseline=True)
    without, _ = fm.sample(S)
    np.testing.assert_allclose(with_b - without, fm.baseline)
    assert temp.shape == (16,) and abs(temp.mean() - 30.0) < 1.5
    assert np.all(without[[0, 1, 3]] == 0) and np.allclose(without[2], fm.gain * S[2])
    fm2 = FieldModel(clean(), seed=5)
    np.testing.assert_array_equal(fm2.baseline, fm.baseline)       # reproducible per seed


def test_default_noise_rarely_fires_at_rest():
    fm = FieldModel(FieldModelConfig(), seed=0)
    b = Binarizer()
    outs = [o for o in run(fm, b, [np.zeros((16, 3))] * 800) if o is not None]
    assert np.mean(np.abs(np.array(outs)) > 0) < 0.01


def test_temperature_drift():
    fm = FieldModel(clean(temp_coeff_t_per_c=2e-6), seed=0)
    f, _ = fm.sample(np.zeros((16, 3)), temperature_c=np.full(16, 35.0))
    np.testing.assert_allclose(f, 10e-6)


def test_bad_config():
    with pytest.raises(ValueError, match="gain_t"):
        FieldModelConfig(gain_t=[1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match=r"16, 3\), got \(3,\)"):
        FieldModel().sample(np.zeros(3))


def test_signal_field_of_many_samples_is_each_sample_s():
    """A leading sample axis (the mismatch tool's whole-recording field) gives what the samples give
    one at a time."""
    fm = FieldModel(seed=0)
    S = np.random.default_rng(3).normal(size=(7, 16, 3))
    np.testing.assert_array_equal(fm.signal_field(S), np.stack([fm.signal_field(s) for s in S]))
    with pytest.raises(ValueError, match=r"got \(7, 15, 3\)"):
        fm.signal_field(S[:, :15])
