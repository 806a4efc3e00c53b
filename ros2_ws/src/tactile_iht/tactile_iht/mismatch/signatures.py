"""Signature statistics of candidate effects, computed on residuals and signals (plain arrays).

Each is cheap, runs before or without rollout fits, and has a known answer on hand-built signals
(tests/tactile_iht/mismatch/test_signatures.py)."""
from __future__ import annotations

import numpy as np
from scipy import signal, stats


def n_eff(r: np.ndarray) -> float:
    """Effective sample count of a residual series (n,) or (n, c) (columns summed), corrected for
    lag-1 autocorrelation rho: n (1 - rho) / (1 + rho), AR(1) approximation, at least 2 per column."""
    r = np.asarray(r, float)
    r = r[:, None] if r.ndim == 1 else r.reshape(len(r), -1)
    total = 0.0
    for c in range(r.shape[1]):
        x = r[:, c] - r[:, c].mean()
        den = float(x @ x)
        rho = float(x[1:] @ x[:-1]) / den if den > 0 else 0.0
        rho = min(max(rho, 0.0), 0.9999)
        total += max(2.0, len(x) * (1 - rho) / (1 + rho))
    return total


def lag_xcorr(ref: np.ndarray, y: np.ndarray, dt: float, max_lag: float) -> tuple[float, float]:
    """Lag (s) by which y trails ref, from the argmax of the normalised cross-correlation of the
    two (1-D, same grid dt), refined by a parabola through the peak. Returns (lag, peak corr)."""
    a = np.asarray(ref, float) - np.mean(ref)
    b = np.asarray(y, float) - np.mean(y)
    cc = signal.correlate(b, a, mode="full")
    lags = signal.correlation_lags(len(b), len(a), mode="full")
    m = np.abs(lags) <= int(round(max_lag / dt))
    cc, lags = cc[m], lags[m]
    k = int(np.argmax(cc))
    frac = 0.0
    if 0 < k < len(cc) - 1:
        y0, y1, y2 = cc[k - 1], cc[k], cc[k + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    norm = np.sqrt((a @ a) * (b @ b))
    return float((lags[k] + frac) * dt), float(cc[k] / norm) if norm > 0 else 0.0


def hac_ols(y: np.ndarray, X: np.ndarray, max_lag: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """OLS of y (n,) on X (n, k) with Newey-West (Bartlett) standard errors. Returns (coef, se)."""
    y, X = np.asarray(y, float), np.asarray(X, float)
    n, k = X.shape
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    u = y - X @ beta
    L = int(max_lag if max_lag is not None else np.floor(4 * (n / 100.0) ** (2 / 9)))
    Xu = X * u[:, None]
    S = Xu.T @ Xu
    for l in range(1, L + 1):
        w = 1 - l / (L + 1)
        G = Xu[l:].T @ Xu[:-l]
        S += w * (G + G.T)
    XtXi = np.linalg.pinv(X.T @ X)
    cov = XtXi @ S @ XtXi
    return beta, np.sqrt(np.maximum(np.diag(cov), 0))


def sign_regression(r: np.ndarray, v: np.ndarray, v0: float = 0.02) -> dict:
    """Coulomb vs viscous fingerprint: regress residual r on [tanh(v/v0), v, 1] with HAC errors.
    Returns {'coulomb_t', 'viscous_t', 'coef'}."""
    X = np.column_stack([np.tanh(v / v0), v, np.ones_like(v)])
    b, se = hac_ols(r, X, max_lag=50)
    t = b / np.maximum(se, 1e-300)
    return {"coef": b.tolist(), "coulomb_t": float(t[0]), "viscous_t": float(t[1])}


def reversal_ratio(r: np.ndarray, v: np.ndarray, fs: float, window_s: float = 0.15, v_min: float = 0.02) -> float:
    """Mean |r| within window_s after sign changes of v (with |v| > v_min around them) divided by
    mean |r| elsewhere. ~1 without a reversal effect; > 1 for backlash/hysteresis-like effects."""
    s = np.sign(np.where(np.abs(v) > v_min, v, 0.0))
    nz = np.flatnonzero(s != 0)
    flips = nz[1:][np.diff(s[nz]) != 0]
    mask = np.zeros(len(r), bool)
    w = int(round(window_s * fs))
    for k in flips:
        mask[k:k + w] = True
    if mask.all() or not mask.any():
        return 1.0
    a = np.abs(r)
    return float(a[mask].mean() / max(a[~mask].mean(), 1e-300))


def loop_area(x: np.ndarray, y: np.ndarray) -> float:
    """|Shoelace area| of the closed (x, y) path, normalised by the bounding box area: 0 for a
    single-valued map, up to 1 for a rectangle loop (hysteresis)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    area = 0.5 * abs(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    box = np.ptp(x) * np.ptp(y)
    return float(area / box) if box > 0 else 0.0


def psd_peak(r: np.ndarray, fs: float, fmin: float = 0.5) -> tuple[float, float]:
    """Frequency (Hz) of the largest Welch PSD peak above fmin and its prominence (peak / median)."""
    f, p = signal.welch(np.asarray(r, float), fs=fs, nperseg=min(len(r), int(4 * fs)))
    m = f >= fmin
    if not m.any():
        return 0.0, 1.0
    k = int(np.argmax(p[m]))
    return float(f[m][k]), float(p[m][k] / max(np.median(p[m]), 1e-300))


def trend(r: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Slope of r over t (units of r per s) and its HAC t-statistic."""
    X = np.column_stack([t - t.mean(), np.ones_like(t)])
    b, se = hac_ols(r, X)
    return float(b[0]), float(b[0] / max(se[0], 1e-300))


def flat_top(y: np.ndarray, rel: float = 1e-3) -> float:
    """Fraction of samples within rel*range of the extreme |y| (saturation makes this large)."""
    a = np.abs(np.asarray(y, float)).ravel()
    top = a.max()
    if top <= 0:
        return 0.0
    return float(np.mean(a >= top * (1 - rel)))


def crosstalk_score(resid: np.ndarray, pred: np.ndarray, neighbours: np.ndarray) -> float:
    """Mean correlation of each channel's residual with its neighbours' predicted signal
    (resid, pred: (n, k); neighbours: (k, k) weights, zero diagonal)."""
    mix = pred @ neighbours.T
    cs = []
    for k in range(resid.shape[1]):
        if np.std(mix[:, k]) > 0 and np.std(resid[:, k]) > 0:
            cs.append(np.corrcoef(resid[:, k], mix[:, k])[0, 1])
    return float(np.mean(cs)) if cs else 0.0


def ljung_box_p(r: np.ndarray, lags: int = 20) -> float:
    """Ljung-Box p-value for whiteness of a 1-D residual."""
    x = np.asarray(r, float) - np.mean(r)
    n = len(x)
    den = x @ x
    if den <= 0 or n <= lags + 1:
        return 1.0
    ac = np.array([x[k:] @ x[:-k] / den for k in range(1, lags + 1)])
    q = n * (n + 2) * np.sum(ac ** 2 / (n - np.arange(1, lags + 1)))
    return float(stats.chi2.sf(q, lags))


def line_share(r_train: np.ndarray, x_train: np.ndarray, r_held: np.ndarray, x_held: np.ndarray) -> float:
    """Share of the held-out residual energy that one line per column, r ~ a + b x, fitted on the
    training residual, removes: 1 - sum((r_h - a - b x_h)^2) / sum(r_h^2) over all columns
    (n, c arrays).
    0: no structure along x; 1: the residual is that line. Fitted on one set and scored on the
    other, so noise alone gives about 0."""
    rt, xt, rh, xh = (np.asarray(a, float) for a in (r_train, x_train, r_held, x_held))
    num, den = 0.0, float(np.sum(rh ** 2))
    for j in range(rt.shape[1]):
        X = np.column_stack([np.ones(len(xt)), xt[:, j]])
        coef, *_ = np.linalg.lstsq(X, rt[:, j], rcond=None)
        pred = coef[0] + coef[1] * xh[:, j]
        num += float(np.sum((rh[:, j] - pred) ** 2))
    return float(1.0 - num / den) if den > 0 else 0.0


def constant_share(r_train: np.ndarray, r_held: np.ndarray) -> float:
    """Share of the held-out residual energy that one constant per column, the training residual's
    mean, removes (as line_share without the slope): a constant offset on a joint gives ~1, a
    line in the joint angle through zero ~0."""
    rt, rh = np.asarray(r_train, float), np.asarray(r_held, float)
    den = float(np.sum(rh ** 2))
    return float(1.0 - np.sum((rh - rt.mean(axis=0)) ** 2) / den) if den > 0 else 0.0
