"""The paper's time-derivative two-buffer binarizer for the real skin (facts: paper_code_release.md 4.3),
implemented as the paper intends, vectorized over taxels and axes.

Per taxel and pad axis, on every new field sample B_j (tesla):

1. axis mapping: the magnetometer axes are permuted and signed into the pad frame
   (pad[:, k] = sign[k] * B[:, perm[k]]), so +x shear means the same thing as in simulation
   (S_x along the translation direction). The release has no such mapping.
2. smoothing (the release's rule, alpha 0.4 over a 10-sample window):
   f_j = B_j for the first `window` samples, then
   f_j = alpha * mean(f[j-10 : j]) + (1 - alpha) * mean(B[j-10 : j]).
   Here the filter runs as a stream; the release recomputes it from scratch over each 60-sample
   window, re-seeding it with raw values at the window start, which only adds noise to the
   history mean.
3. two buffers over the last history + current = 50 + 10 filtered values:
   d = mean(f[-10:]) - mean(f[-60:-10]). The "current" value is the mean of the last 10 samples
   as the paper intends (the release takes one sample, f[-10]: a bug).
4. x, y: +1 if d > thr, -1 if d < -thr, else 0.  z: 1 if |d| > thr (any change), else 0.

Output starts once 60 samples have been seen (before that :meth:`Binarizer.update` returns None,
as the release only logs until its deques are full).

Units of the default thresholds: tesla. The release's thresholds (x 0.75, y 0.70, z 0.67) are in
the raw units of the Digit Plexus publisher, which the facts describe as uT-like; the MLX90393
library this project's serial firmware uses reports uT. /reskin/raw carries tesla (the contract),
so the defaults are the release's numbers read as microtesla: 0.75e-6, 0.70e-6, 0.67e-6 T.
They are per *pad* axis (after the mapping). The field model (tactile/field_model.py) is calibrated
against these same numbers, so sim raw mode and the robot agree whatever the absolute unit was.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import constants as C


@dataclass
class BinarizerConfig:
    """Parameters of the two-buffer rule (defaults: the release's values, thresholds in tesla)."""

    history: int = 50
    """Samples in the history buffer (its mean is the reference)."""
    current: int = 10
    """Samples in the current buffer (its mean is compared with the reference)."""
    window: int = 10
    """Smoothing window, samples."""
    alpha: float = 0.4
    """Smoothing weight of the previous filtered values (1 - alpha on the raw values)."""
    thresholds: list[float] = field(default_factory=lambda: [0.75e-6, 0.70e-6, 0.67e-6])
    """Per pad axis x, y, z change thresholds, tesla (the release's 0.75, 0.70, 0.67 read as uT)."""
    axis_perm: list[int] = field(default_factory=lambda: [0, 1, 2])
    """pad axis k takes magnetometer axis axis_perm[k]."""
    axis_sign: list[int] = field(default_factory=lambda: [1, 1, 1])
    """sign (+1/-1) applied to pad axis k after the permutation."""
    num_taxels: int = C.NUM_TAXELS
    """Taxels per sample."""

    def __post_init__(self) -> None:
        for name in ("history", "current", "window", "num_taxels"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not 0.0 <= float(self.alpha) < 1.0:
            raise ValueError(f"alpha must be in [0, 1), got {self.alpha}")
        thr = np.asarray(self.thresholds, dtype=np.float64)
        if thr.shape != (3,) or not np.all(np.isfinite(thr)) or np.any(thr <= 0):
            raise ValueError(f"thresholds must be 3 finite values > 0 (tesla, pad x/y/z), got {self.thresholds}")
        if sorted(int(p) for p in self.axis_perm) != [0, 1, 2] or len(self.axis_perm) != 3:
            raise ValueError(f"axis_perm must be a permutation of [0, 1, 2], got {self.axis_perm}")
        if len(self.axis_sign) != 3 or any(int(s) not in (-1, 1) for s in self.axis_sign):
            raise ValueError(f"axis_sign must be 3 values in {{-1, 1}}, got {self.axis_sign}")
        self.thresholds = thr.tolist()
        self.axis_perm = [int(p) for p in self.axis_perm]
        self.axis_sign = [int(s) for s in self.axis_sign]


def mag_to_pad(field_mag: np.ndarray, perm, sign) -> np.ndarray:
    """Magnetometer axes -> pad axes. (..., 3) -> (..., 3)."""
    return np.asarray(field_mag)[..., list(perm)] * np.asarray(sign, dtype=np.float64)


def pad_to_mag(field_pad: np.ndarray, perm, sign) -> np.ndarray:
    """Inverse of :func:`mag_to_pad`. (..., 3) -> (..., 3)."""
    out = np.empty_like(np.asarray(field_pad, dtype=np.float64))
    out[..., list(perm)] = np.asarray(field_pad) * np.asarray(sign, dtype=np.float64)
    return out


class _Window:
    """Ring buffer of (k, n, 3) samples kept twice over (at i and i + k), so the last m <= k samples
    are always one contiguous slice: a view, no copy, no fancy indexing."""

    def __init__(self, k: int, n: int) -> None:
        self.k = k
        self.buf = np.zeros((2 * k, n, 3))
        self.count = 0

    def push(self, x: np.ndarray) -> None:
        i = self.count % self.k
        self.buf[i] = x
        self.buf[i + self.k] = x
        self.count += 1

    def last(self, m: int, skip: int = 0) -> np.ndarray:
        """The m samples before the `skip` most recent ones, oldest first: (m, n, 3) view."""
        end = (self.count % self.k) + self.k - skip
        return self.buf[end - m:end]


class Binarizer:
    """Streaming two-buffer binarizer over (num_taxels, 3) samples. Not thread-safe."""

    def __init__(self, cfg: BinarizerConfig | None = None) -> None:
        self.cfg = cfg or BinarizerConfig()
        c = self.cfg
        self._thr = np.asarray(c.thresholds, dtype=np.float64)
        self._perm = np.asarray(c.axis_perm)
        self._sign = np.asarray(c.axis_sign, dtype=np.float64)
        self._len = c.history + c.current
        self._raw = _Window(c.window, c.num_taxels)
        self._filt = _Window(max(self._len, c.window), c.num_taxels)

    def reset(self) -> None:
        """Forget all history (e.g. after a sensor reconnect or re-zero)."""
        self._raw.count = self._filt.count = 0

    @property
    def ready(self) -> bool:
        return self._filt.count >= self._len

    def filter_step(self, field_pad: np.ndarray) -> np.ndarray:
        """Push one pad-frame sample (n, 3) tesla through the smoother; returns f_j (n, 3)."""
        c = self.cfg
        if self._filt.count < c.window:
            f = np.array(field_pad, dtype=np.float64)
        else:
            # f_j = alpha * mean(f[j-w:j]) + (1 - alpha) * mean(B[j-w:j]) (both before pushing j)
            f = c.alpha * self._filt.last(c.window).mean(axis=0) + (1.0 - c.alpha) * self._raw.last(c.window).mean(axis=0)
        self._raw.push(field_pad)
        self._filt.push(f)
        return f

    def update(self, field_mag: np.ndarray) -> np.ndarray | None:
        """One field sample (num_taxels, 3) tesla in magnetometer axes -> signs (num_taxels, 3)
        int8 (x, y in {-1,0,1}, z in {0,1}, pad axes), or None while the buffers fill."""
        c = self.cfg
        b = np.asarray(field_mag, dtype=np.float64)
        if b.shape != (c.num_taxels, 3):
            raise ValueError(f"field sample must have shape ({c.num_taxels}, 3), got {b.shape}")
        if not np.isfinite(b).all():
            raise ValueError("field sample contains non-finite values")
        self.filter_step(b[:, self._perm] * self._sign)
        if not self.ready:
            return None
        return self.decide(self.change())

    def change(self) -> np.ndarray:
        """d = mean(last `current` filtered) - mean(the `history` before them); (n, 3) tesla."""
        c = self.cfg
        return self._filt.last(c.current).mean(axis=0) - self._filt.last(c.history, skip=c.current).mean(axis=0)

    def decide(self, d: np.ndarray) -> np.ndarray:
        out = (d > self._thr).astype(np.int8) - (d < -self._thr).astype(np.int8)
        out[:, 2] = np.abs(out[:, 2])
        return out


def step_response_peak(cfg: BinarizerConfig | None = None, samples: int | None = None) -> float:
    """Largest change d the binarizer computes after a unit step in its input (dimensionless,
    <= 1): a step of height h reaches |d| = h * peak at the best moment. Used by the field model's
    calibration."""
    cfg = cfg or BinarizerConfig(num_taxels=1)
    one = BinarizerConfig(history=cfg.history, current=cfg.current, window=cfg.window, alpha=cfg.alpha, num_taxels=1)
    b = Binarizer(one)
    n = samples or 3 * (cfg.history + cfg.current + cfg.window)
    pre = cfg.history + cfg.current + cfg.window
    peak = 0.0
    for j in range(pre + n):
        b.filter_step(np.full((1, 3), 1.0 if j >= pre else 0.0))
        if b.ready:
            peak = max(peak, float(b.change()[0, 0]))
    return peak
