"""A magnetometer-like field model of the ReSkin palm, driven by the skin model's continuous
signals, so the simulation can publish /reskin/raw and the real binarizer runs on it unchanged
(sim_node raw mode, the ReSkin board emulator).

Input: the skin model's continuous signals S, shape (16, 3), pad frame (S_x, S_y signed shear,
S_z >= 0 normal; tactile_iht.tactile.skin, thresholded there with eps = 1e-2).
Output: field (16, 3) tesla in *magnetometer* axes, and temperature (16,) deg C:

    B_pad = gain * S                              (gain: (3,) tesla per unit signal, pad axes)
    B     = pad_to_mag(B_pad) + baseline + noise + temp_coeff * (T - T0)

Calibration (``gain`` left at None): gain_k = threshold_k / (eps * peak), where threshold_k is the
binarizer's per-axis threshold and peak its response to a unit step
(:func:`binarizer.step_response_peak`). Then, under clean conditions (noise 0, no drift), a step
of S from rest to a value with |S_k| > eps makes the binarizer output sign(S_k) (x, y) or 1 (z),
which is what the skin model's thresholded output says; a step with |S_k| < eps gives 0. The
binarizer detects *changes* (about 0.8 s long), so during sustained contact it decays to 0 and a
release gives the opposite shear sign / a z pulse, while the thresholded skin model reports the
contact state: that gap is the paper's, by design (facts 4.3), and not something a field model can
remove.

Usage (sim_node)::

    fm = FieldModel(FieldModelConfig(), seed=0)
    field_t, temp_c = fm.sample(S)                      # like /reskin/raw (baseline removed)
    raw_t, temp_c = fm.sample(S, with_baseline=True)    # like the chip itself (emulator)
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import constants as C
from .binarizer import BinarizerConfig, pad_to_mag, step_response_peak


@dataclass
class FieldModelConfig:
    """Parameters of the field model. Field values in tesla, temperatures in deg C."""

    gain_t: list[float] | None = None
    """Tesla per unit skin signal on pad axes x, y, z; None = calibrated against `binarizer`."""
    baseline_mean_t: list[float] = field(default_factory=lambda: [0.0, 0.0, -400e-6])
    """Mean no-contact field of a taxel (magnetometer axes): the skin's magnetised particles."""
    baseline_spread_t: float = 60e-6
    """Per-taxel, per-axis std of the baseline around its mean (drawn once per seed)."""
    noise_t: list[float] = field(default_factory=lambda: [0.15e-6, 0.15e-6, 0.25e-6])
    """White noise std per magnetometer axis, per sample. 0 = clean."""
    temperature_c: float = 30.0
    """Mean chip temperature."""
    temperature_spread_c: float = 1.0
    """Per-taxel std of the temperature around its mean (drawn once per seed)."""
    temp_coeff_t_per_c: float = 0.0
    """Field drift per deg C away from `temperature_c` (all axes); 0 = no drift."""
    binarizer: BinarizerConfig = field(default_factory=BinarizerConfig)
    """The binarizer this model is calibrated for (thresholds and axis mapping)."""
    eps: float = C.TACTILE_EPS
    """The skin model's deadband that the calibration maps onto the binarizer threshold."""
    num_taxels: int = C.NUM_TAXELS
    """Taxels."""

    def __post_init__(self) -> None:
        if self.gain_t is not None:
            g = np.asarray(self.gain_t, dtype=np.float64)
            if g.shape != (3,) or not np.all(np.isfinite(g)) or np.any(g <= 0):
                raise ValueError(f"gain_t must be 3 finite values > 0 (tesla per unit signal) or None, got {self.gain_t}")
        for name in ("baseline_mean_t", "noise_t"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be 3 finite values (tesla), got {getattr(self, name)}")
        if np.any(np.asarray(self.noise_t) < 0) or self.baseline_spread_t < 0 or self.temperature_spread_c < 0:
            raise ValueError("noise_t, baseline_spread_t and temperature_spread_c must be >= 0")
        if self.eps <= 0:
            raise ValueError(f"eps must be > 0, got {self.eps}")


def calibrated_gain(binarizer: BinarizerConfig, eps: float = C.TACTILE_EPS) -> np.ndarray:
    """(3,) tesla per unit signal on pad axes: a step of height eps just reaches the threshold."""
    return np.asarray(binarizer.thresholds, dtype=np.float64) / (eps * step_response_peak(binarizer))


class FieldModel:
    """Skin signals -> magnetometer field. Per-taxel baseline and temperature are drawn from `seed`."""

    def __init__(self, cfg: FieldModelConfig | None = None, seed: int | None = 0) -> None:
        self.cfg = cfg or FieldModelConfig()
        c = self.cfg
        self.gain = np.asarray(c.gain_t, dtype=np.float64) if c.gain_t is not None else calibrated_gain(c.binarizer, c.eps)
        self._perm, self._sign = c.binarizer.axis_perm, c.binarizer.axis_sign
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        """Redraw the per-taxel baseline (n, 3) tesla and temperature (n,) deg C."""
        c = self.cfg
        self.rng = np.random.default_rng(seed)
        n = c.num_taxels
        self.baseline = np.asarray(c.baseline_mean_t) + c.baseline_spread_t * self.rng.standard_normal((n, 3))
        self.temperature = c.temperature_c + c.temperature_spread_c * self.rng.standard_normal(n)

    def signal_field(self, signals: np.ndarray) -> np.ndarray:
        """The contact part of the field: S (..., n, 3) pad frame -> (..., n, 3) tesla, magnetometer
        axes (a leading axis: many samples at once)."""
        s = np.asarray(signals, dtype=np.float64)
        if s.shape[-2:] != (self.cfg.num_taxels, 3):
            raise ValueError(f"skin signals must have shape (..., {self.cfg.num_taxels}, 3), got {s.shape}")
        return pad_to_mag(s * self.gain, self._perm, self._sign)

    def sample(self, signals: np.ndarray, with_baseline: bool = False,
               temperature_c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """One reading. signals: (n, 3) skin signals S. Returns (field (n, 3) tesla in magnetometer
        axes, temperature (n,) deg C). with_baseline=False gives what reskin_node publishes after
        its baseline subtraction; True what the chip reports. temperature_c overrides the model's
        per-taxel temperature (e.g. a heating scenario)."""
        c = self.cfg
        b = self.signal_field(signals)
        temp = self.temperature if temperature_c is None else np.broadcast_to(np.asarray(temperature_c, float), (c.num_taxels,))
        if c.temp_coeff_t_per_c:
            b = b + c.temp_coeff_t_per_c * (temp - c.temperature_c)[:, None]
        if np.any(np.asarray(c.noise_t) > 0):
            b = b + np.asarray(c.noise_t) * self.rng.standard_normal(b.shape)
        if with_baseline:
            b = b + self.baseline
        return b, np.array(temp, dtype=np.float64)
