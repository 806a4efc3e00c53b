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

    @property
    def held_gain(self) -> float:
        return 1.0 - self.held_rss / self.held_rss0 if self.held_rss0 > 0 else 0.0


def fit(prob: Problem, effects: list[Effect], base: State, x0: np.ndarray | None = None,
        max_iter: int = 5) -> FitResult:
    """Levenberg-Marquardt (Marquardt scaling) from x0 (default: the no-effect values) on top of
    `base`. A trial step is rolled out alone; the finite-difference Jacobian is computed only at an
    accepted one (its rollout is cached, so only the perturbations are rolled out)."""
    lo, hi, step, null = (np.concatenate(a) for a in zip(*[bounds(e) for e in effects]))
    k = len(lo)
    theta = np.clip(null if x0 is None else np.asarray(x0, float), lo, hi)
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
            J = np.zeros((len(r), k))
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
    lam = 1e-3
    cur = float(r @ r)
    for _ in range(max_iter):
        A = J.T @ J
        gvec = J.T @ r
        D = np.diag(np.maximum(np.diag(A), 1e-12))
        improved = False
        for _ in range(3):
            try:
                delta = -np.linalg.solve(A + lam * D, gvec)
            except np.linalg.LinAlgError:
                delta = -np.linalg.lstsq(A + lam * D, gvec, rcond=None)[0]
            t_new = np.clip(theta + delta, lo, hi)
            r_new = evaluate(t_new, False)[0]
            new = float(r_new @ r_new)
            if new < cur:
                rel = (cur - new) / max(cur, 1e-300)
                theta, r, cur = t_new, r_new, new
                J = evaluate(theta, True)[1]
                lam = max(lam / 3, 1e-7)
                improved = True
                break
            lam *= 5
        if not improved or rel < 1e-4:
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
                     blocks={"held_before": g0, "held_after": g1})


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
