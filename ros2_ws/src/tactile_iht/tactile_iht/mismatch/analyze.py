"""The mismatch analysis: replay, locate, name (greedy selection over the library with held-out,
BIC and interval gates, confusable pairs fitted jointly), and what stays unexplained."""
from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from .. import constants as C
from ..sim.scene import SceneConfig
from ..transforms import wxyz_to_xyzw
from . import decide
from .fit import FitResult, Problem, fit, held_rss
from .library import BY_NAME, CONFUSABLE, LIBRARY, Effect, available, bounds, tied
from .model import Channel, State
from .recording import Recording, excitation_report, validate
from .replay import Replayer
from . import windows
from .signatures import constant_share, lag_xcorr, line_share, psd_peak, reversal_ratio

DBIC_MAX = -10.0      # accept only if Delta BIC (n_eff-corrected) is below this
HELD_GAIN_MIN = 0.05  # and the held-out residual energy falls by at least 5 %
LATER_GAIN_MIN = 0.10  # a second/third effect must earn more: model-form error of the first is not a new effect
Z95 = 1.96
UNEXPLAINED_RATIO = 1.5  # normalised residual RMS (1 = noise floor) above which a group is "not explained"
BACKLASH_SWITCH_NM = (0.001, 0.002, 0.004, 0.008)  # side-switch widths profiled (model.backlash_offset)
PRUNED = ("tilt",)      # components tested one by one on held-out data (_prune; the COM: _fit_com)
COM_START_M = 0.008     # COM offset starts: 0 and +-8 mm along each direction across gravity
INTERNAL_START_HZ = (1.0, 2.0, 4.0, 8.0, 15.0)  # internal-mass frequency starts (and the PSD peak)
# Pad-friction starts, 0.1-3 in steps of 15 %: where the object slides, the residual has narrow
# valleys in mu (graph case contact_friction/26, mu 0.3: held-out q 20x noise at 0.3, 115x at 0.2,
# 580x at 0.4 and 555x at 1.0, the no-effect value, from which the local fit ended at 1.13)
CONTACT_MU_STARTS = tuple(float(x) for x in np.geomspace(0.1, 3.0, 25))
CONSTANT_OF_LINE = 0.9   # a line whose constant alone removes >= 90 % of what the line removes is an offset
LINE_TEXT = "a line in each joint's angle (a joint spring or another position-dependent torque)"
CONSTANT_TEXT = ("a constant offset in each joint's reading (not position-dependent: a constant per joint removes "
                 "as much as a line in the angle; a reading offset that the hand's servo does not see)")
LINE_SHARE_MIN = 0.5     # share of the joint remainder that a line in q explains: a structured remainder
# (benchmark: joint stiffness 0.93 after backlash was fitted to it, the coulomb+tilt pair 0.74 after
# coulomb with tilt not found; every other case <= 0.19)


@dataclass
class Analysis:
    accepted: list[dict] = field(default_factory=list)
    candidates: list[dict] = field(default_factory=list)
    verdict: str = "nothing_missing"
    unexplained: list[dict] = field(default_factory=list)
    unidentifiable: dict = field(default_factory=dict)
    # fitted effects the data cannot name (a confusable pair not separated, a delay without an
    # independent stream timing the physics, a stand-in for untestable object effects): not in
    # `accepted`, not written to the overlay; each with its alternatives, estimates and the fix
    ambiguous: list[dict] = field(default_factory=list)
    locate: dict = field(default_factory=dict)
    residual: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    state: State = field(default_factory=State)
    unchecked: list[str] = field(default_factory=list)  # object effects this recording cannot test (weakly excited)
    # groups whose held-out residual after the fits is above noise and reproducibility (threshold
    # UNEXPLAINED_RATIO * sqrt(1 + floor^2)): {group, held_rms_norm (x noise), threshold}
    above_threshold: list[dict] = field(default_factory=list)
    runtime_s: float = 0.0
    problem: Problem | None = None
    # which replay was used: {"mode": "whole"/"windowed", "window_s", "how": "auto"/"set", "reason",
    # "line", "measured"} (windows.Choice)
    replay: dict = field(default_factory=dict)


def _ci_excludes_null(e: Effect, th, se) -> list[int]:
    null = bounds(e)[3]
    idx = [0] if e.name == "internal_mass" else range(e.k)
    return [i for i in idx if np.isfinite(se[i]) and abs(th[i] - null[i]) > Z95 * se[i]]


def _summary(f: FitResult, effects: list[Effect]) -> dict:
    out, a = [], 0
    for e in effects:
        th, se = f.theta[a:a + e.k], f.se[a:a + e.k]
        a += e.k
        sig = _ci_excludes_null(e, th, se)
        params = {p: {"value": float(v), "ci95": [float(v - Z95 * s), float(v + Z95 * s)] if np.isfinite(s) else None,
                      "unit": e.unit_of(p)}
                  for p, v, s in zip(e.params, th, se) if not e.per_joint or e.params.index(p) in sig}
        unit = e.unit if isinstance(e.unit, str) else dict(zip(e.params, e.unit))
        out.append({"effect": e.name, "meaning": e.meaning, "unit": unit, "params": params,
                    "significant": [e.params[i] for i in sig], "ci_excludes_null": bool(sig)})
    return {"effects": out, "dbic": f.dbic, "n": f.n, "n_eff": f.n_eff, "train_rss_before": f.rss0,
            "train_rss_after": f.rss, "held_rss_before": f.held_rss0, "held_rss_after": f.held_rss,
            "held_gain": f.held_gain, "held_groups_before": f.blocks.get("held_before", {}),
            "held_groups_after": f.blocks.get("held_after", {})}


def _above_floor(before: dict, after: dict, floor_rss: dict | None) -> bool:
    """The held-out residual energy fell, in some channel group, by more than what the simulation
    cannot reproduce of itself there (chaos_floor); True without per-group numbers."""
    floor_rss = floor_rss or {}
    return any(before[g] - after[g] > floor_rss.get(g, 0.0) for g in before if g != "_all" and g in after) if before else True


def _passes(s: dict, floor_rss: dict | None = None, gain_min: float = HELD_GAIN_MIN) -> bool:
    """The acceptance gates: n_eff-corrected BIC, held-out gain (in some channel group also larger
    than what the simulation cannot reproduce of itself there), interval excluding the no-effect value."""
    above = _above_floor(s.get("held_groups_before", {}), s.get("held_groups_after", {}), floor_rss)
    return (s["dbic"] < DBIC_MAX and s["held_gain"] >= gain_min and above
            and all(e["ci_excludes_null"] for e in s["effects"]))


def _mode_seen(e: Effect, th: np.ndarray) -> bool:
    """False for an internal mass whose fitted frequency sits at a bound of its range: rigid (at the
    top) or never excited (at the bottom), i.e. extra object mass, not a moving one. It then cannot
    add to object_mass in their joint test (the wide mass x2 case split the mass into x1.49 and a
    0.185 kg "internal mass" at 20 Hz)."""
    if e.name != "internal_mass":
        return True
    lo, hi = (float(b[1]) for b in bounds(e)[:2])
    return lo + 0.02 * (hi - lo) < float(th[1]) < hi - 0.02 * (hi - lo)


def _best_start(prob: Problem, e: Effect | list[Effect], state: State, starts: list) -> np.ndarray:
    """Of several starting points (on top of `state`) of one effect or of several fitted together,
    the one with the least training residual energy: one rollout batch. For parameters whose
    residual has several minima (a frequency, a COM direction), so the local fit does not start in
    the wrong valley."""
    effects = e if isinstance(e, list) else [e]
    offs = np.cumsum([0] + [x.k for x in effects])
    states = []
    for x in starts:
        st = state.copy()
        for ef, a, b in zip(effects, offs[:-1], offs[1:]):
            ef.set(st, np.asarray(x, float)[a:b])
        states.append(st)
    sims = prob.simulate(prob.train, states)
    rss = [float(np.sum(prob.vector(prob.train, [s[i] for s in sims], st)[0] ** 2)) for i, st in enumerate(states)]
    return np.asarray(starts[int(np.argmin(rss))], float)


def _x0(prob: Problem, e: Effect, state: State) -> np.ndarray | None:
    """Starting points (on top of `state`) where the no-effect value has no gradient, or where the
    residual has several minima (internal-mass frequency, pad friction: the best of a coarse set)."""
    if e.name == "saturation":
        top = max(float(np.abs(c.rec.field).max()) for c in prob.train if c.rec.has_tactile)
        return np.array([1.0 / top])
    if e.name in ("actuation_delay", "sensor_delay"):
        # delay first from the cross-correlation of measured and replayed joint motion (facts 1.3)
        lags, w = [], []
        base = State()
        for c in prob.train:
            p = c.predict(prob.simulate([c], [base])[0][0], base)["q"]
            for j in range(16):
                y = c.rec.q[:, j]
                if np.std(p[:, j]) > 0.02 and np.all(np.isfinite(y)):
                    lag, cc = lag_xcorr(np.gradient(p[:, j]), np.gradient(y), 1.0 / C.PD_HZ, 0.15)
                    lags.append(lag); w.append(np.var(p[:, j]) * max(cc, 0))
        if lags and sum(w) > 0:
            lo, hi, _, _ = bounds(e)
            return np.clip([float(np.average(lags, weights=w))], lo, hi)
        return None
    if e.name == "internal_mass":
        c = prob.train[0]
        r = c.residual(c.predict(prob.simulate([c], [state])[0][0], state))["obj"]
        f, _ = psd_peak(np.linalg.norm(r[:, :3], axis=1), C.MOCAP_HZ, fmin=1.0)
        freqs = sorted({float(np.clip(f, 1.0, 15.0)), *INTERNAL_START_HZ})
        return _best_start(prob, e, state, [np.array([0.02, fq]) for fq in freqs])
    if e.name == "contact_friction":
        return _best_start(prob, e, state, [np.array([mu]) for mu in (1.0, *CONTACT_MU_STARTS)])
    return None


def locate(prob: Problem, st: State, label: str) -> dict:
    """Per-channel normalised residual RMS, ranked; the worst 1 s windows; regimes."""
    chans, out = prob.train + prob.held, {"channels": [], "windows": [], "regimes": {}}
    sims = prob.simulate(chans, [st])
    per = {}
    reg = {"moving_pos": [], "moving_neg": [], "still": [], "after_reversal": [], "contact": [], "no_contact": []}
    for c, s in zip(chans, sims):
        b = prob.blocks(c, s[0], st)
        names = {"q": list(C.JOINT_NAMES), "obj": ["obj_x", "obj_y", "obj_z", "obj_rx", "obj_ry", "obj_rz"],
                 "tac": [f"taxel_{k}.{a}" for k in range(16) for a in ("bx", "by", "bz")]}
        for g, blk in b.items():
            for j, nm in enumerate(names[g]):
                per.setdefault(nm, []).append(blk[:, j])
        q = b["q"]
        t = c.rec.t_js - c.rec.t_js[0]
        e = np.sqrt(np.mean(q ** 2, axis=1))
        for w0 in np.arange(0, t[-1] - 1.0, 1.0):
            m = (t >= w0) & (t < w0 + 1.0)
            jw = int(np.argmax(np.mean(q[m] ** 2, axis=0)))
            out["windows"].append({"recording": c.rec.name, "t0": float(w0), "t1": float(w0 + 1),
                                   "rms": float(np.sqrt(np.mean(e[m] ** 2))), "worst_joint": C.JOINT_NAMES[jw]})
        qd = np.gradient(c.rec.q, c.rec.t_js, axis=0)
        for j in range(16):
            v = qd[:, j]
            reg["moving_pos"].append(q[v > 0.05, j]); reg["moving_neg"].append(q[v < -0.05, j])
            reg["still"].append(q[np.abs(v) <= 0.05, j])
            rr = reversal_ratio(q[:, j], v, C.PD_HZ)
            reg["after_reversal"].append(np.array([rr]))
        if c.rec.has_tactile and "tac" in b:
            act = np.abs(c.rec.field).reshape(len(c.rec.field), -1).max(1) > 2e-6
            reg["contact"].append(b["tac"][act].ravel()); reg["no_contact"].append(b["tac"][~act].ravel())
    rms = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in per.items()}
    out["channels"] = sorted(({"channel": k, "rms": v} for k, v in rms.items()), key=lambda d: -d["rms"])
    out["windows"] = sorted(out["windows"], key=lambda d: -d["rms"])[:8]
    for k, v in reg.items():
        v = [x for x in v if x.size]
        if v:
            x = np.concatenate(v)
            out["regimes"][k] = float(np.mean(x)) if k == "after_reversal" else float(np.sqrt(np.mean(x ** 2)))
    out["label"] = label
    return out


def group_rms(prob: Problem, st: State, chans) -> dict[str, float]:
    sims = prob.simulate(chans, [st])
    acc: dict[str, list] = {}
    for c, s in zip(chans, sims):
        for g, blk in prob.blocks(c, s[0], st).items():
            acc.setdefault(g, []).append(blk.ravel())
    return {g: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for g, v in acc.items()}


def joint_line_share(prob: Problem, st: State, constant: bool = False) -> float:
    """signatures.line_share of the joint residual (normalised) along the measured joint angles:
    fitted on the training recordings, scored on the held-out ones. constant: the share one
    constant per joint removes instead (signatures.constant_share)."""
    parts = {}
    for name, chans in (("train", prob.train), ("held", prob.held)):
        sims = prob.simulate(chans, [st])
        r = [prob.blocks(c, s[0], st)["q"] for c, s in zip(chans, sims)]
        parts[name] = (np.concatenate(r), np.concatenate([c.rec.q for c in chans]))
    if constant:
        return constant_share(parts["train"][0], parts["held"][0])
    return line_share(*parts["train"], *parts["held"])


def chaos_floor(prob: Problem, st: State, n: int = 3) -> dict[str, float]:
    """Normalised RMS by which replays from initial states within the measurement noise differ
    from the nominal replay (held-out recordings): residual below this is not attributable."""
    acc: dict[str, list] = {}
    for c in prob.held:
        sims = c.rep.run([st.engine] * (n + 1), np.concatenate([c.rep.nominal_states(), c.rep.perturbed_states(n)]))
        p0 = c.predict(sims[0], st)
        for s in sims[1:]:
            p = c.predict(s, st)
            r = c.residual(p)
            r0 = c.residual(p0)
            for g in r:
                acc.setdefault(g, []).append(((r[g] - r0[g]) / prob.sigma[g]).ravel())
    out = {g: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for g, v in acc.items()}
    out["_rss"] = {g: float(np.sum(np.concatenate(v) ** 2) / n) for g, v in acc.items()}
    return out


def _prune(prob: Problem, e: Effect, state: State, f: FitResult, fixed: np.ndarray | None = None) -> FitResult:
    """Backward elimination on the held-out recordings, for an effect whose components are
    separate physical directions (PRUNED): while setting one more component to its no-effect value
    lowers the held-out residual energy, fix it there and refit the others (kept only if the refit
    is no worse on held-out data than what it replaces). A direction the training recording barely
    constrains otherwise takes up what the replay cannot reproduce there: a COM offset of 8 mm
    across the cylinder was fitted with 6 mm along it, which doubled the held-out joint residual.
    fixed: parameters already held (fit's mask)."""
    null = bounds(e)[3]
    fixed = np.zeros(e.k, bool) if fixed is None else np.asarray(fixed, bool).copy()
    while (~fixed).sum() > 1:
        free = [i for i in np.flatnonzero(~fixed) if f.theta[i] != null[i]]
        trials = []
        for i in free:
            th = f.theta.copy()
            th[i] = null[i]
            st = state.copy()
            e.set(st, th)
            trials.append((i, th, st))
        if not trials:
            break
        prob.simulate(prob.held, [t[2] for t in trials])     # one batch; held_groups reads the cache
        rss = [held_rss(prob, t[2]) for t in trials]
        b = int(np.argmin(rss))
        if not rss[b] < f.held_rss:
            break
        mask = fixed.copy()
        mask[trials[b][0]] = True
        g = fit(prob, [e], state, trials[b][1], fixed=mask)
        if not g.held_rss <= f.held_rss:
            break
        f, fixed = g, mask
    return f


def gravity_in_object(prob: Problem, state: State) -> tuple[np.ndarray, float]:
    """Gravity's direction in the object's frame (unit, mean over the training recordings' object
    poses, under the tilt in `state`) and the 95th percentile of its angle from that mean (deg):
    how far the object turns relative to gravity."""
    gs = []
    for c in prob.train:
        ok = np.all(np.isfinite(c.rec.obj_quat), axis=1)
        g = c.rep.gravity(state.engine)
        gs.append(Rotation.from_quat(wxyz_to_xyzw(c.rec.obj_quat[ok])).inv().apply(g / np.linalg.norm(g)))
    g = np.concatenate(gs)
    m = g.mean(axis=0)
    m /= np.linalg.norm(m)
    return m, float(np.percentile(np.degrees(np.arccos(np.clip(g @ m, -1.0, 1.0))), 95))


def _com_basis(g: np.ndarray) -> np.ndarray:
    """Columns: two directions across gravity (the first is the object axis most perpendicular to
    it, with its gravity component removed) and gravity, all in the object frame."""
    ax = np.eye(3)[int(np.argmin(np.abs(g)))]
    u1 = ax - (ax @ g) * g
    u1 /= np.linalg.norm(u1)
    return np.column_stack([u1, np.cross(g, u1), g])


def _fit_com(prob: Problem, e: Effect, state: State, floor_rss: dict | None) -> tuple[FitResult, dict | None]:
    """The COM offset, fitted across gravity first. A COM shift along gravity changes no gravity
    torque, so it shows only as far as the object turns relative to gravity; in the contact
    benchmark the object turns 2-12 deg, and fits from different starts ended anywhere along the
    gravity line, with training residuals within 1 % (an 8 mm offset mostly along gravity came out
    as 2.2 mm across it). So: the two components across gravity (best of 0 and +-8 mm along each,
    then _prune), then the component along gravity, fitted alone with the others held. It is kept
    (and the components not pruned refitted with it) only if it lowers the held-out residual, in
    some channel group, by more than the simulation's own non-reproducibility there
    (_above_floor). Returns the fit in the object frame, and, when the component along gravity
    was not kept, what is not identified."""
    g, turn = gravity_in_object(prob, state)
    B = _com_basis(g)
    eb = replace(e, params=("across_1", "across_2", "along_gravity"), set=lambda st, th: e.set(st, B @ th))
    starts = [np.zeros(3)] + [sg * COM_START_M * np.eye(3)[i] for i in range(2) for sg in (1, -1)]
    plane = np.array([False, False, True])
    f = fit(prob, [eb], state, _best_start(prob, eb, state, starts), fixed=plane)
    f = _prune(prob, eb, state, f, plane)
    f1 = fit(prob, [eb], state, f.theta, fixed=~plane)      # one perturbation per step
    along = None
    if f1.held_rss < f.held_rss and _above_floor(f.blocks["held_after"], f1.blocks["held_after"], floor_rss):
        f = fit(prob, [eb], state, f1.theta, fixed=f.fixed & ~plane)
    else:
        along = {"direction": [float(x) for x in g], "frame": "object", "object_turn_deg": turn,
                 "reason": f"the COM component along gravity (object-frame direction {np.round(g, 3).tolist()}) changes "
                           f"no gravity torque while the object turns only {turn:.1f} deg relative to gravity "
                           "(95th percentile): it did not lower the held-out residual beyond the reproducibility "
                           "floor, so it is left at 0 and only the components across gravity are estimated",
                 "fix": "record the grasped object in a few hand orientations (tilt the hand by 20-30 deg) so "
                        "gravity acts along another object axis"}
    cov = B @ f.cov @ B.T
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    blind = np.isinf(f.se) & ~f.fixed   # fitted components without sensitivity
    se[np.any(np.abs(B[:, blind]) > 1e-9, axis=1)] = np.inf
    se[np.diag(cov) <= 0] = np.inf       # an axis only the held components span: no interval
    return replace(f, theta=B @ f.theta, se=se, cov=cov), along


def _fit_candidate(prob: Problem, e: Effect, state: State, floor_rss: dict | None = None) -> dict:
    """One candidate fitted alone on top of `state`: its summary, with the fitted state."""
    t0 = time.time()
    if e.per_joint and e.kind == "engine":
        # screen with one value shared by all joints; fit per joint only if that is promising (always
        # for an effect without a common sign, e.screen False: the tied value is then only the start)
        et = tied(e)
        ft = fit(prob, [et], state)
        s = _summary(ft, [et])
        if not e.screen or s["dbic"] < 0 or s["held_gain"] >= 0.02:   # lenient: the tied value may fit half the joints
            screen = {"dbic": s["dbic"], "held_gain": s["held_gain"]}
            f = fit(prob, [e], state, np.full(16, ft.theta[0]))
            s = _summary(f, [e])
            s["tied"] = screen   # kept for the report: it does not predict the per-joint fit (docs/mismatch.md)
        else:
            f = ft
            s["screened_out"] = True
    elif e.name == "backlash":
        # the width of the side switch is a nuisance parameter of the play model: profiled (the
        # fit is post-rollout, cheap), the best training fit kept
        fits = []
        for w in BACKLASH_SWITCH_NM:
            st = state.copy()
            st.sensor.backlash_tau = w
            fits.append(fit(prob, [e], st))
        f = min(fits, key=lambda x: x.rss)
        s = _summary(f, [e])
        s["dbic"] += float(np.log(f.n_eff))   # the profiled width is one more parameter
        s["backlash_switch_nm"] = float(f.state.sensor.backlash_tau)
    elif e.name == "com_offset":
        f, along = _fit_com(prob, e, state, floor_rss)
        s = _summary(f, [e])
        if along:
            s["effects"][0]["not_identified"] = along
    else:
        f = fit(prob, [e], state, _x0(prob, e, state))
        if e.name in PRUNED:
            f = _prune(prob, e, state, f)
        s = _summary(f, [e])
    s["runtime_s"], s["state"] = time.time() - t0, f.state
    return s


def analyze(cfg: SceneConfig, train: list[Recording], held: list[Recording], progress=print,
            only: list[str] | None = None, workers: int | None = None, replay: str | float = "auto") -> Analysis:
    """workers: candidate fits run at once (default: one per two cores, at least 2; each rollout
    batch also uses two threads). replay: "auto" (windows.choose: the whole recording unless its
    replay's reproducibility says otherwise), "whole", or a window length in seconds (windowed,
    multiple-shooting replay; Replayer)."""
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1 (candidate fits run at once), got {workers!r}")
    replay = windows.parse_replay(replay)
    # single-threaded BLAS: its products here are small (J^T J), and its idle threads spin against
    # the rollout threads (wide object-mass case on 2 cores: 45 -> 28 s of CPU, 18.8 -> 15.9 s)
    with threadpool_limits(limits=1, user_api="blas"):
        return _analyze(cfg, train, held, progress, only, workers or max(2, (os.cpu_count() or 2) // 2), replay)


def verdict(res: "Analysis") -> str:
    """The verdict from what was named, found but not named, and left."""
    if not res.accepted and any(u.get("outside_library") for u in res.unexplained):
        return "unexplained"      # structured, and not by anything the library has
    if res.ambiguous and not res.accepted:
        return "ambiguous"        # something was found, the data cannot name it
    if res.unexplained:
        return "unexplained" if not res.accepted else "partly_explained"
    if res.accepted:
        # explained only with every group's held-out residual within noise and reproducibility;
        # residual left above it (even if most of the excess is gone) is partly explained
        return "partly_explained" if res.above_threshold else "explained"
    if res.unchecked:
        return "nothing_detected"  # among what this recording can test; `unchecked` lists the rest
    return "nothing_missing"


def residual_line(a: "Analysis") -> str:
    """The held-out residual beside the verdict: "held-out q 8.6x noise (threshold 1.5x)", per group
    above its threshold; else the largest group's multiple within it."""
    after = a.residual.get("after", {}).get("held", {})
    if a.above_threshold:
        return "; ".join(f"held-out {x['group']} {x['held_rms_norm']:.1f}x noise (threshold {x['threshold']:.1f}x)"
                         for x in a.above_threshold)
    if not after:
        return ""
    g = max(after, key=after.get)
    return f"held-out residual within noise and reproducibility (largest: {g} {after[g]:.1f}x noise)"


def _analyze(cfg: SceneConfig, train: list[Recording], held: list[Recording], progress, only: list[str] | None,
             workers: int, replay: str | float = "auto") -> Analysis:
    t_start = time.time()
    res = Analysis()
    for r in train + held:
        res.warnings += validate(r)
    if not held:
        res.warnings.append("no held-out recording given: the held-out gate uses the last 30 % of each recording")
        raise ValueError("need at least one held-out recording (different commands) besides the training ones; "
                         "pass --held-out REC (or several recordings: the last is held out)")
    rep = excitation_report(train[0])
    for r in train[1:]:
        rep = {k: v for k, v in rep.items() if k in excitation_report(r)}
    res.unidentifiable = rep
    progress(f"[mismatch] replaying {len(train)} training + {len(held)} held-out recordings")
    prob = Problem([Channel(Replayer(cfg, r)) for r in train], [Channel(Replayer(cfg, r)) for r in held])
    reps = [c.rep for c in prob.train + prob.held]
    choice = windows.choose(reps, prob.sigma, UNEXPLAINED_RATIO) if replay == "auto" else windows.fixed(replay)
    if choice.window_s is not None:
        windows.apply(reps, choice)
        prob = Problem(prob.train, prob.held)   # its rollouts and noise floors are the windowed replay's
    res.replay = {"mode": choice.mode, "window_s": choice.window_s, "how": choice.how, "reason": choice.reason,
                  "line": choice.line(), "measured": choice.measured}
    progress(f"[mismatch] {choice.line()}")
    res.problem = prob
    for c in prob.train + prob.held:   # replayed from the simulator's exact start: its motion is known
        if c.rep.sim_start:
            res.warnings = [w for w in res.warnings if not w.startswith(f"{c.rec.name}: the object is moving")]
    has_obj = all(c.rec.has_object for c in prob.train)
    has_tac = all(c.rec.has_tactile for c in prob.train)
    base = State()
    res.residual["before"] = {"train": group_rms(prob, base, prob.train), "held": group_rms(prob, base, prob.held)}
    res.locate["before"] = locate(prob, base, "before")
    floor0 = chaos_floor(prob, base)
    floor_rss = floor0.pop("_rss")
    res.residual["reproducibility_floor"] = floor0
    cands = [e for e in LIBRARY if available(e, has_obj, has_tac) and (only is None or e.name in only)]
    lim = {g: UNEXPLAINED_RATIO * np.sqrt(1.0 + floor0.get(g, 0.0) ** 2) for g in res.residual["before"]["held"]}
    if all(v <= lim[g] for g, v in res.residual["before"]["held"].items()):
        progress("[mismatch] held-out residual is within the noise and the simulation's own reproducibility: nothing to explain")
        cands = []
    skip = [e.name for e in cands if e.name in rep and "no " in rep[e.name] and not rep[e.name].startswith(decide.WEAK)]
    cands = [e for e in cands if e.name not in skip]
    state, accepted_names = base, []
    summaries: dict[str, dict] = {}
    for rnd in range(3):
        pool = [e for e in cands if e.name not in accepted_names]
        if rnd > 0:  # later rounds refit only the promising ones
            pool = sorted((e for e in pool if e.name in summaries and summaries[e.name]["dbic"] < DBIC_MAX
                           and summaries[e.name]["held_gain"] >= HELD_GAIN_MIN), key=lambda e: summaries[e.name]["dbic"])[:3]
        if not pool:
            break
        round_s = {}
        # the candidates are independent fits on the same state: run them in threads (the rollouts
        # release the GIL), the costly per-joint engine effects first; reported in library order
        order = sorted(pool, key=lambda e: (not (e.per_joint and e.kind == "engine"), e.kind != "engine"))
        with ThreadPoolExecutor(max_workers=max(1, min(workers, len(pool)))) as ex:
            futs = {e.name: ex.submit(_fit_candidate, prob, e, state, floor_rss) for e in order}
            for e in pool:
                s = futs[e.name].result()
                s["round"] = rnd + 1
                round_s[e.name] = s
                progress(f"[mismatch] round {rnd + 1}: {e.name:18s} dBIC {s['dbic']:12.1f}  held-out gain "
                         f"{100 * s['held_gain']:6.1f} %  CI excl. null {s['effects'][0]['ci_excludes_null']}  ({s['runtime_s']:.1f} s)")
        summaries.update(round_s)
        if rnd == 0:
            res.candidates = [{k: v for k, v in s.items() if k != "state"} for s in round_s.values()]
        gmin = HELD_GAIN_MIN if rnd == 0 else LATER_GAIN_MIN
        ok = sorted((s for s in round_s.values() if _passes(s, floor_rss, gmin)), key=lambda s: s["dbic"])
        if not ok:
            break
        win = ok[0]
        name = win["effects"][0]["effect"]
        if name in decide.DELAYS:
            win, name = _decide_delay(win, round_s, lambda x: _passes(x, floor_rss, gmin), floor_rss, rep, progress)
        # confusable partners that also passed: fit jointly; keep each only if it adds to the other
        for pa, pb in CONFUSABLE:
            if name not in (pa, pb) or win.get("status") == "ambiguous":
                continue
            other = pb if name == pa else pa
            if {name, other} == set(decide.DELAYS):
                continue   # decided above from the independent streams
            forced = any({name, other} == set(p) for p in decide.AMBIGUOUS_PAIRS)
            other_ok = other in round_s and _passes(round_s[other], floor_rss, gmin)
            if other not in round_s or other in accepted_names or not (other_ok or forced):
                continue
            ea, eb = BY_NAME[name], BY_NAME[other]
            sjs = state
            if "backlash" in (name, other):
                sjs = state.copy()
                sjs.sensor.backlash_tau = (win if name == "backlash" else round_s[other])["state"].sensor.backlash_tau
            # the joint model nests both single fits: start from the better of them (the other
            # effect at its no-effect value) unless both estimates together fit better. Both
            # together double-count substitutes: two extra masses made the joint fit of internal
            # mass + object mass 5,755 BIC units worse than internal mass alone (seed 806)
            va, vb, na, nb = _vals(win, ea), _vals(round_s[other], eb), bounds(ea)[3], bounds(eb)[3]
            x0 = _best_start(prob, [ea, eb], sjs, [np.concatenate(x) for x in ((va, vb), (va, nb), (na, vb))])
            fj = fit(prob, [ea, eb], sjs, x0)
            sj = _summary(fj, [ea, eb])
            add_other = sj["dbic"] - win["dbic"]            # Delta BIC of adding `other` to `name`
            add_name = sj["dbic"] - round_s[other]["dbic"]  # Delta BIC of adding `name` to `other`
            sig_a = sj["effects"][0]["ci_excludes_null"] and _mode_seen(ea, fj.theta[:ea.k])
            sig_b = sj["effects"][1]["ci_excludes_null"] and _mode_seen(eb, fj.theta[ea.k:])
            gain_b = 1 - fj.held_rss / max(win["held_rss_after"], 1e-300)
            gain_a = 1 - fj.held_rss / max(round_s[other]["held_rss_after"], 1e-300)
            # as for an effect added in a later round (_passes): the held-out residual must also fall,
            # in some channel group, by more than the simulation's own non-reproducibility there
            above_b = _above_floor(win["held_groups_after"], sj["held_groups_after"], floor_rss)
            above_a = _above_floor(round_s[other]["held_groups_after"], sj["held_groups_after"], floor_rss)
            need_b = add_other < DBIC_MAX and sig_b and gain_b >= HELD_GAIN_MIN and above_b
            need_a = add_name < DBIC_MAX and sig_a and gain_a >= HELD_GAIN_MIN and above_a
            choice = decide.pair_choice(name, other, need_a, need_b, other_ok)
            progress(f"[mismatch] joint test {name} + {other}: dBIC of adding {other} {add_other:.1f}, of adding "
                     f"{name} {add_name:.1f} -> {choice}")
            win.setdefault("joint_tests", []).append({"with": other, "dbic_add_other": float(add_other),
                                                      "dbic_add_self": float(add_name), "choice": choice})
            if choice == "ambiguous":
                tests = win["joint_tests"]
                win = dict(win, status="ambiguous", alternatives=[name, other],
                           estimates={name: _estimate(win, BY_NAME[name]), other: _estimate(round_s[other], BY_NAME[other])},
                           reason=f"{name} and {other} each explain the data alone and neither adds to the other in the "
                                  "joint fit: this recording does not separate them",
                           fix=_fix(rep, [name, other]))
                win["joint_tests"] = tests
                break
            if choice == "both":
                sj["round"], sj["state"], sj["joint_tests"] = win["round"], fj.state, win["joint_tests"]
                win = sj
                break
            if choice == other:
                tests = win["joint_tests"]
                win = round_s[other]
                win.setdefault("joint_tests", []).extend(tests)
                name = other
        state = win["state"]
        for e in win["effects"]:
            accepted_names.append(e["effect"])
        accepted_names += [n for n in win.get("alternatives", []) if n not in accepted_names]
        entry = {k: v for k, v in win.items() if k != "state"}
        (res.ambiguous if win.get("status") == "ambiguous" else res.accepted).append(entry)
    state = _polish(prob, res, state, progress)
    res.state = state
    res.residual["after"] = {"train": group_rms(prob, state, prob.train), "held": group_rms(prob, state, prob.held)}
    res.locate["after"] = locate(prob, state, "after")
    # unexplained: groups still well above the noise floor on held-out data, and above what the
    # simulation itself reproduces from initial states within the measurement noise
    floor = chaos_floor(prob, state)
    floor.pop("_rss")
    res.residual["reproducibility_floor"] = floor
    for g, v in res.residual["after"]["held"].items():
        b = res.residual["before"]["held"][g]
        lim = UNEXPLAINED_RATIO * np.sqrt(1.0 + floor.get(g, 0.0) ** 2)
        if v > lim:   # above noise and reproducibility: the verdict cannot be `explained`
            res.above_threshold.append({"group": g, "held_rms_norm": float(v), "threshold": float(lim)})
        if v <= lim or (b ** 2 - 1) <= 0:
            continue
        entry = {"group": g, "held_rms_norm": v, "before": b, "excess_left": float((v ** 2 - 1) / (b ** 2 - 1)),
                 "top_channels": [c for c in res.locate["after"]["channels"] if c["channel"].startswith(
                     {"q": "joint", "obj": "obj", "tac": "taxel"}[g])][:4],
                 "windows": res.locate["after"]["windows"][:3]}
        if g == "q" and _joint_structure(res, prob, state, entry, b, v, progress):
            continue
        if entry["excess_left"] > 0.2:
            res.unexplained.append(entry)
    # stand-ins: with the object barely moving, a whole-hand/contact effect that explains only part
    # of the data may fit because of the object-side effects that cannot be tested here
    named = [e["effect"] for x in res.accepted for e in x["effects"]]
    demote = decide.stand_ins(named, [u["group"] for u in res.unexplained], rep) if has_obj else []
    weak = decide.weak_object_effects(rep) if has_obj else []
    cand = {c["effects"][0]["effect"]: c for c in res.candidates}

    def alone(names):   # what the untestable object effects fitted alone gave (round 1)
        return {w: dict(_estimate(cand[w], BY_NAME[w]), held_gain_alone=cand[w]["held_gain"]) for w in names if w in cand}

    if demote:
        keep = []
        for x in res.accepted:
            effs = [e["effect"] for e in x["effects"]]
            if any(n in demote for n in effs):
                progress(f"[mismatch] {','.join(effs)}: partly explained while the object barely moves -> not named")
                res.ambiguous.append(dict(x, status="ambiguous", alternatives=effs + [w for w in weak if w not in effs],
                                          estimates={**{n: _estimate(x, BY_NAME[n]) for n in effs},
                                                     **alone(w for w in weak if w not in effs)},
                                          reason="explains the data only partly (residual left in "
                                                 + ", ".join(u["group"] for u in res.unexplained)
                                                 + ") while the object-side effects it can stand in for are not testable here",
                                          fix=rep[weak[0]][len(decide.WEAK):]))
            else:
                keep.append(x)
        res.accepted = keep
    # an ambiguity among stand-ins or object effects, with the object barely moving: the object-side
    # effects this recording cannot test are alternatives too (a 15 mm COM offset along the cylinder
    # came out as "tilt or object_mass")
    for x in res.ambiguous:
        alts = x.get("alternatives", [])
        extra = decide.untestable_alternatives(alts, rep) if has_obj else []
        if extra:
            x["alternatives"] = alts + extra
            x.setdefault("estimates", {}).update(alone(extra))
            x["reason"] = x.get("reason", "") + "; the object barely moves, so the object-side effects it cannot test are alternatives too"
            x.setdefault("fix", rep[weak[0]][len(decide.WEAK):])
    named = {e["effect"] for x in res.accepted for e in x["effects"]}
    res.unchecked = [w for w in weak if w not in named]
    for x in res.accepted:   # named although weakly excited: say why both hold
        for e in x["effects"]:
            if e["effect"] in weak:
                e["weakly_excited_but_named"] = (
                    "the excitation report lists it as weakly excited (the object barely moves relative to the "
                    "hand), yet it passed every gate on this data (dBIC, held-out gain beyond the simulation's own "
                    "reproducibility, an interval excluding no effect)"
                    + (" and no group is left above noise" if not res.above_threshold else "")
                    + ": the name rests on a small signal, so its value is less certain than the interval says; "
                    + rep[e["effect"]][len(decide.WEAK):].split("; ")[-1])
    res.verdict = verdict(res)
    if any(set(x.get("alternatives", [])) == set(decide.DELAYS) for x in res.ambiguous):
        res.warnings.append("a delay was found, but actuation vs joint-sensor delay are not separable from this data "
                            "(see ambiguous): the value is reliable, the name is not")
    res.runtime_s = time.time() - t_start
    return res


def _polish(prob: Problem, res: Analysis, state: State, progress) -> State:
    """All fitted engine/sensor effects refitted together from their greedy values. A later round
    fits its effect with the earlier ones held, so an earlier effect keeps what it absorbed of the
    later one: an actuation delay of 30 ms with 0.03 N*m of dry friction came out as 32 ms with the
    friction 25 % low. Kept only if the joint fit lowers both the training and the held-out residual;
    the accepted entries' values are updated (intervals from the joint fit)."""
    entries = [x for x in res.accepted + res.ambiguous if x.get("effects")]
    names = [e["effect"] for x in entries for e in x["effects"]]
    if len(names) < 2 or len(set(names)) != len(names) or "com_offset" in names or "backlash" in names:
        return state
    effs = [BY_NAME[n] for n in names]
    x0 = np.concatenate([_vals({"state": state}, e) for e in effs])
    f = fit(prob, effs, State(), x0)
    f0 = held_rss(prob, state)
    if not (f.rss < _train_rss(prob, state) and f.held_rss <= f0):
        return state
    progress(f"[mismatch] joint refit of {', '.join(names)}: training and held-out residual lower -> kept")
    summ = _summary(f, effs)
    by = {e["effect"]: e for e in summ["effects"]}
    for x in entries:
        x["effects"] = [dict(by[e["effect"]], **{k: v for k, v in e.items() if k not in by[e["effect"]]})
                        for e in x["effects"]]
        x["joint_refit"] = names
        for e in x["effects"]:   # an ambiguous entry's estimates: the refitted value of the effect it fitted
            if e["effect"] in x.get("estimates", {}):
                x["estimates"][e["effect"]] = {p: v["value"] for p, v in e["params"].items()}
    return f.state


def _train_rss(prob: Problem, st: State) -> float:
    sims = prob.simulate(prob.train, [st])
    return float(np.sum(prob.vector(prob.train, [s[0] for s in sims], st)[0] ** 2))


def _joint_structure(res: Analysis, prob: Problem, state: State, entry: dict, before: float, after: float,
                     progress) -> bool:
    """The joint residual left, tested against a term the library lacks: one line per joint in the
    joint angle (a joint spring, a position-dependent torque), fitted on the training recordings and
    scored on the held-out ones. Tested even when most of the excess is gone (20 % of a large
    residual is still far above noise). If the remainder is such a line, it is reported; if that line
    also explains the residual before anything was fitted at least as well as the accepted effects
    did, the joint-side effects are stand-ins for it and are not named. True if reported."""
    entry["line_in_q_share"] = share = joint_line_share(prob, state)
    progress(f"[mismatch] joint residual left: {100 * share:.0f} % of it is a line in the joint angle")
    if share < LINE_SHARE_MIN:
        return False
    # a constant per joint is a line with no slope: a reading offset, not a position-dependent torque
    entry["constant_share"] = const = joint_line_share(prob, state, constant=True)
    constant = const >= CONSTANT_OF_LINE * share
    what = CONSTANT_TEXT if constant else LINE_TEXT
    entry["structure"] = what
    res.unexplained.append(entry)
    line_before = joint_line_share(prob, State())
    gain = 1.0 - after ** 2 / before ** 2
    entry["line_before_share"], entry["accepted_gain"] = line_before, gain
    if constant:
        progress(f"[mismatch] joint residual left: {100 * const:.0f} % of it is a constant per joint")
    if res.accepted and line_before >= gain:
        entry["outside_library"] = (f"{what}, which no library effect models (it explains {100 * line_before:.0f} % "
                                    f"of the joint residual, the accepted effects {100 * gain:.0f} %)")
        _demote_joint_stand_ins(res, share, progress, what)
    return True


def _demote_joint_stand_ins(res: Analysis, share: float, progress, what: str = "") -> None:
    """The joint remainder is structured along q (outside the library): the accepted effects that act
    on the joints fitted part of it and may be stand-ins; they are reported, not named."""
    keep = []
    for x in res.accepted:
        effs = [e["effect"] for e in x["effects"]]
        if any(BY_NAME[n].needs for n in effs):
            keep.append(x)
            continue
        progress(f"[mismatch] {','.join(effs)}: leaves a joint residual that is {100 * share:.0f} % a line in q -> not named")
        res.ambiguous.append(dict(x, status="ambiguous", alternatives=effs,
                                  estimates={n: _estimate(x, BY_NAME[n]) for n in effs},
                                  reason=f"fits part of the joint residual, but {100 * share:.0f} % of what it leaves "
                                         "is a line in the joint angle, which no library effect models: it may "
                                         "stand in for an effect outside the library ("
                                         + ("a constant offset in the joint reading" if what == CONSTANT_TEXT
                                            else "e.g. joint stiffness") + ")",
                                  fix=("compare the joint readings with the true angles at a few known poses (a "
                                       "constant difference is a reading offset)" if what == CONSTANT_TEXT else
                                       "check the joints for a spring-like torque (hold poses across the range: the "
                                       "error grows with the angle)") + "; the simulator needs that term, not this one"))
    res.accepted = keep


def _decide_delay(win: dict, round_s: dict, passes, floor_rss: dict, rep: dict, progress) -> tuple[dict, str]:
    """Actuation vs joint-sensor delay from the independent streams (decide.delay_name)."""
    name = win["effects"][0]["effect"]
    s_act = round_s.get("actuation_delay")
    if s_act is None:
        verdict, ev = decide.NOT_SEPARABLE, {"reason": "actuation delay not fitted (restricted library)"}
    else:
        verdict, ev = decide.delay_name(s_act, floor_rss)
    progress(f"[mismatch] delay name from object pose/tactile: {verdict} ({ev.get('reason', '')})")
    if verdict in decide.DELAYS and verdict != name:
        if verdict in round_s and passes(round_s[verdict]):
            win, name = round_s[verdict], verdict
        else:
            ev = dict(ev, reason=ev.get("reason", "") + f" (but {verdict} was not fitted or fails the gates)")
            verdict = decide.NOT_SEPARABLE
    win = dict(win, delay_evidence=ev)
    if verdict == decide.NOT_SEPARABLE:
        both = [n for n in decide.DELAYS if n in round_s]
        win.update(status="ambiguous", alternatives=list(decide.DELAYS),
                   estimates={n: _estimate(round_s[n], BY_NAME[n]) for n in both},
                   reason="actuation vs joint-sensor delay: " + ev.get("reason", "") + "; the value is reliable, the name is not",
                   fix=rep.get("actuation_vs_sensor_delay",
                               "record a motion that moves the object with the fingers (object pose) or loads the pad "
                               "(tactile) while the joints move, so the physics' timing is seen outside the joint stream"))
    return win, name


def _estimate(s: dict, e: Effect) -> dict:
    """The fitted parameters of effect e in a summary (for ambiguous reports)."""
    for x in s.get("effects", []):
        if x["effect"] == e.name:
            return {p: v["value"] for p, v in x["params"].items()}
    try:
        return {p: float(v) for p, v in zip(e.params, _vals(s, e))}
    except Exception:
        return {}


def _fix(rep: dict, names: list[str]) -> str:
    msgs = [rep[n][len(decide.WEAK):] if rep[n].startswith(decide.WEAK) else rep[n] for n in names if n in rep]
    if msgs:
        return msgs[0]
    if set(names) == {"tilt", "object_mass"}:
        return ("add free-hand motion (no object) through several finger poses: tilt changes every link's gravity "
                "torque, object mass only the grasped load; or lift/tilt the grasped object")
    return "record motion that excites the two effects differently"


def _vals(s: dict, e: Effect) -> np.ndarray:
    th = s["state"]
    st = State()
    # read back the fitted parameters from the candidate's state
    lo, hi, step, null = bounds(e)
    x = null.copy()
    src = {"actuation_delay": lambda: [th.engine.act_delay], "sensor_delay": lambda: [th.sensor.sensor_delay],
           "torque_scale": lambda: th.engine.torque_scale, "coulomb": lambda: th.engine.coulomb,
           "viscous": lambda: th.engine.viscous, "encoder_offset": lambda: th.engine.encoder_offset, "backlash": lambda: th.sensor.backlash, "tilt": lambda: th.engine.tilt,
           "object_mass": lambda: [th.engine.mass_scale], "com_offset": lambda: th.engine.com_offset,
           "internal_mass": lambda: [th.engine.internal_mass, th.engine.internal_freq],
           "contact_friction": lambda: [th.engine.pad_friction if th.engine.pad_friction is not None else 1.0],
           "taxel_crosstalk": lambda: [th.sensor.crosstalk], "sensor_hysteresis": lambda: [th.sensor.hysteresis],
           "drift": lambda: [th.sensor.drift], "saturation": lambda: [th.sensor.inv_saturation]}
    x[:] = np.asarray(src[e.name](), float)
    del st
    return x
