"""Fitting named effects to recordings: batched finite-difference Levenberg-Marquardt on the
noise-normalised residual of every training recording, with covariance-based intervals, an
autocorrelation-corrected BIC, and the held-out residual."""
from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from .library import Effect, bounds
from .model import FLOORS, Channel, State, noise_floor
from .signatures import n_eff

GROUPS = ("q", "obj", "tac")
FTOL = 1e-4          # LM stops when a step gains, or is predicted to gain, less than this share of the residual
ROLLOUT_CACHE = 24   # rollouts kept (about 2 MB each for 8 s of contact)


def key_of(obj) -> bytes:
    """Cheap exact key of a parameter dataclass (for rollout / held-out caches)."""
    parts = []
    for k, v in obj.__dict__.items():
        parts.append(k.encode() + (b"N" if v is None else np.asarray(v, float).tobytes()))
    return b"|".join(parts)


class Problem:
    """Training and held-out recordings of one scene, with per-channel noise scales from the
    baseline replay (the tool's estimate, never the generator's). Rollouts are kept in a small
    recent-use cache keyed by the engine parameters: the no-effect replay every candidate starts
    from, a trial point whose Jacobian is needed next, the fitted state scored again."""

    def __init__(self, train: list[Channel], held: list[Channel]):
        self.train, self.held = train, held
        self.evals = 0
        self._held_cache: dict[bytes, dict] = {}
        self._sims: OrderedDict[tuple[int, bytes], object] = OrderedDict()
        self._lock = threading.Lock()   # fits of several candidates run in threads (analyze)
        base = State()
        res = [c.residual(c.predict(s[0], base)) for c, s in zip(train, self.simulate(train, [base]))]
        self.sigma = {g: noise_floor(np.concatenate([r[g] for r in res]), FLOORS[g]) for g in res[0]}

    def simulate(self, chans: list[Channel], states: list[State]):
        """Per channel: one SimOut per state. Each distinct set of engine parameters not in the cache
        is rolled out once, all of them in one batch (mujoco.rollout's threads). Thread-safe: two
        threads asking for the same parameters at once may both roll them out (same result)."""
        out = []
        for c in chans:
            keys = [key_of(st.engine) for st in states]
            with self._lock:
                have = {k: self._sims[(id(c), k)] for k in keys if (id(c), k) in self._sims}
            todo: dict[bytes, object] = {}
            for k, st in zip(keys, states):
                if k not in have:
                    todo.setdefault(k, st.engine)
            if todo:
                have.update(zip(todo, c.rep.run(list(todo.values()))))
            with self._lock:
                self.evals += len(todo)
                for k in keys:
                    self._sims[(id(c), k)] = have[k]
                    self._sims.move_to_end((id(c), k))
                while len(self._sims) > ROLLOUT_CACHE:
                    self._sims.popitem(last=False)
            out.append([have[k] for k in keys])
        return out

    def blocks(self, c: Channel, sim, st: State) -> dict[str, np.ndarray]:
        r = c.residual(c.predict(sim, st))
        return {g: r[g] / self.sigma[g] for g in GROUPS if g in r}

    def vector(self, chans, sims, st: State) -> tuple[np.ndarray, list]:
        parts, layout, off = [], [], 0
        for c, s in zip(chans, sims):
            b = self.blocks(c, s, st)
            for g in GROUPS:
                if g in b:
                    layout.append((g, off, b[g].shape))
                    parts.append(b[g].ravel())
                    off += b[g].size
        return np.concatenate(parts), layout


def _neff(r: np.ndarray, layout) -> float:
    """Autocorrelation-corrected sample count of a stacked residual, per block (signatures.n_eff)."""
    return sum(n_eff(r[off:off + int(np.prod(shape))].reshape(shape)) for _, off, shape in layout)


def _mask(layout, cols: list[int]) -> np.ndarray:
    n = layout[-1][1] + int(np.prod(layout[-1][2]))
    m = np.zeros(n, bool)
    for g, off, shape in layout:
        if g == "q":
            blk = np.zeros(shape, bool)
            blk[:, cols] = True
            m[off:off + blk.size] = blk.ravel()
    return m


@dataclass
class FitResult:
    effects: tuple[str, ...]
    theta: np.ndarray
    se: np.ndarray
    rss0: float
    rss: float
    n: int
    n_eff: float
    dbic: float
    held_rss0: float
    held_rss: float
    state: State
    blocks: dict = field(default_factory=dict)
    cov: np.ndarray | None = None   # of theta (n_eff-corrected; zero rows for fixed parameters)
    fixed: np.ndarray | None = None  # the parameters held at x0

    @property
    def held_gain(self) -> float:
        return 1.0 - self.held_rss / self.held_rss0 if self.held_rss0 > 0 else 0.0


def bounded_step(A: np.ndarray, g: np.ndarray, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 lam: float) -> np.ndarray:
    """The damped Gauss-Newton step (A + lam diag(A)) d = -g within the bounds. A parameter at a
    bound that the descent pushes further out is held there; one that the step would carry past a
    bound is put on it, and the others are solved again given that move (clipping alone leaves them
    with a step computed for a move that does not happen)."""
    held = ((theta <= lo) & (g > 0)) | ((theta >= hi) & (g < 0))
    d = np.zeros(len(theta))
    for _ in range(len(theta)):
        free = ~held
        if not free.any():
            break
        M = A[np.ix_(free, free)]
        M = M + lam * np.diag(np.maximum(np.diag(M), 1e-12))
        rhs = -(g[free] + A[np.ix_(free, held)] @ d[held])
        try:
            d[free] = np.linalg.solve(M, rhs)
        except np.linalg.LinAlgError:
            d[free] = np.linalg.lstsq(M, rhs, rcond=None)[0]
        t = theta + d
        over = free & ((t < lo) | (t > hi))
        if not over.any():
            break
        d[over] = np.clip(t, lo, hi)[over] - theta[over]
        held |= over
    return d


def fit(prob: Problem, effects: list[Effect], base: State, x0: np.ndarray | None = None,
        max_iter: int = 8, fixed: np.ndarray | None = None) -> FitResult:
    """Levenberg-Marquardt (Marquardt scaling) from x0 (default: the no-effect values) on top of
    `base`. A trial step is rolled out alone; the finite-difference Jacobian is computed only at an
    accepted one (its rollout is cached, so only the perturbations are rolled out); steps respect
    the bounds (bounded_step). Every trial of an engine-side fit costs a rollout, so it stops after
    max_iter accepted steps, at a rejected one (retries below), or when a step gains, or is
    predicted to gain, less than FTOL of the residual energy (relative, not in BIC units: n_eff is
    small while the residual is still structured). The loop it replaced retried a rejected step
    twice with the damping x5 from 1e-3, which left the step as it was (three trials moved a
    Coulomb estimate by 0.2 %), and stopped after 5 steps (a doubled object mass at x1.94).
    fixed: a mask of parameters held at their x0 value (not fitted, not counted in the BIC; not for
    per-joint effects)."""
    lo, hi, step, null = (np.concatenate(a) for a in zip(*[bounds(e) for e in effects]))
    theta = np.clip(null if x0 is None else np.asarray(x0, float), lo, hi)
    fixed = np.zeros(len(lo), bool) if fixed is None else np.asarray(fixed, bool)
    if fixed.any() and any(e.per_joint for e in effects):
        raise ValueError("fixed parameters are not supported for per-joint effects")
    lo, hi = np.where(fixed, theta, lo), np.where(fixed, theta, hi)
    k = int((~fixed).sum())
    offs = np.cumsum([0] + [e.k for e in effects])

    def state_of(th):
        st = base.copy()
        for e, a, b in zip(effects, offs[:-1], offs[1:]):
            e.set(st, th[a:b])
        return st

    # perturbation plan: per-joint effects perturb joints {g, g+4, g+8, g+12} together (fingers are
    # separate chains), each column masked to its finger's (engine) or its own (sensor) q channel.
    plan = []
    for e, a in zip(effects, offs[:-1]):
        if e.per_joint:
            for g in range(4):
                cols = [g + 4 * f for f in range(4)]
                plan.append(([a + c for c in cols], [(a + c, list(range(4 * (c // 4), 4 * (c // 4) + 4))
                             if e.kind == "engine" else [c]) for c in cols]))
        else:
            for i in range(e.k):
                if not fixed[a + i]:
                    plan.append(([a + i], [(a + i, None)]))

    def evaluate(th, with_jac):
        """Residual at th, and the Jacobian there if with_jac (one rollout batch)."""
        states = [state_of(th)]
        h = np.where(th + step <= hi, step, -step)
        if with_jac:
            for idx, _ in plan:
                t2 = th.copy()
                t2[idx] += h[idx]
                states.append(state_of(t2))
        sims = prob.simulate(prob.train, states)
        r, layout = prob.vector(prob.train, [s[0] for s in sims], states[0])
        J = None
        if with_jac:
            J = np.zeros((len(r), len(th)))
            for p, (idx, cols) in enumerate(plan):
                r2, _ = prob.vector(prob.train, [s[p + 1] for s in sims], states[p + 1])
                d = r2 - r
                for j, c in cols:
                    J[:, j] = (d if c is None else d * _mask(layout, c)) / h[j]
        return r, J, layout

    r0 = evaluate(null, False)[0] if x0 is not None else None
    r, J, layout = evaluate(theta, True)
    if r0 is None:
        r0 = r
    rss0 = float(r0 @ r0)
    cur = float(r @ r)
    # after a rejected step, the damping goes up to at least 1 (about half the step) and it is tried
    # again: in a sensor-side fit (no rollout) up to 3 max_iter times; in an engine-side fit only
    # before the first accepted step (an overshoot from the start). Later retries cost a rollout
    # each, and their half steps zig-zag along the Coulomb kink: one more retry in the few-parameter
    # fits made the wide object-mass case 10 % slower, two in every engine-side fit 40 %.
    lam, steps = 1e-3, 0
    engine = any(e.kind == "engine" for e in effects)
    retries = 1 if engine else 3 * max_iter
    while steps < max_iter:
        A = J.T @ J
        gvec = J.T @ r
        delta = bounded_step(A, gvec, theta, lo, hi, lam)
        if -(2 * gvec @ delta + delta @ A @ delta) < FTOL * cur:
            break                                # the linear model promises nothing that matters
        t_new = np.clip(theta + delta, lo, hi)
        r_new = evaluate(t_new, False)[0]
        new = float(r_new @ r_new)
        if not new < cur:                        # (a NaN residual is a rejected step too)
            if retries == 0 or (engine and steps > 0):
                break
            retries -= 1
            lam = max(10 * lam, 1.0)             # try again at about half the step or less
            continue
        rel = (cur - new) / cur
        theta, r, cur, steps = t_new, r_new, new, steps + 1
        J = evaluate(theta, True)[1]
        lam = max(lam / 3, 1e-7)
        if rel < FTOL:
            break
    neff = _neff(r, layout)
    n = len(r)
    st = state_of(theta)
    neff = max(neff, k + 2.0)
    s2 = cur / max(n - k, 1)
    A = J.T @ J
    cov = np.linalg.pinv(A) * s2 * (n / neff)
    se = np.sqrt(np.maximum(np.diag(cov), 0))
    se[np.all(J == 0, axis=0)] = np.inf     # no sensitivity: not identifiable from this data
    dbic = neff * np.log(max(cur, 1e-300) / max(rss0, 1e-300)) + k * np.log(neff)
    # held-out
    g0, g1 = held_groups(prob, base), held_groups(prob, st)
    return FitResult(tuple(e.name for e in effects), theta, se, rss0, cur, n, neff, float(dbic), g0["_all"], g1["_all"], st,
                     blocks={"held_before": g0, "held_after": g1}, cov=cov, fixed=fixed)


def held_rss(prob: Problem, st: State) -> float:
    return held_groups(prob, st)["_all"]


def held_groups(prob: Problem, st: State) -> dict[str, float]:
    """Held-out residual energy (normalised) per channel group and in all ("_all")."""
    if not prob.held:
        return {"_all": float("nan")}
    key = key_of(st.engine) + b"#" + key_of(st.sensor)
    if key in prob._held_cache:
        return prob._held_cache[key]
    sims = prob.simulate(prob.held, [st])
    r, layout = prob.vector(prob.held, [s[0] for s in sims], st)
    out = {"_all": float(r @ r)}
    for g, off, shape in layout:
        seg = r[off:off + int(np.prod(shape))]
        out[g] = out.get(g, 0.0) + float(seg @ seg)
    prob._held_cache[key] = out
    return out
