"""The replay's choice between one replay of the whole recording and a windowed (multiple-shooting)
replay, from the simulation's own reproducibility: how far replays from initial states within the
measurement's uncertainty drift apart (`divergence`), against time since their start.

`choose`, per recording: a recording that starts at the simulator's start (Replayer.sim_start:
its initial state is known exactly, no uncertainty to propagate) keeps the whole replay. Otherwise
the whole replay's spread (RMS over the recording, x the noise floor, per group: what
analyze.chaos_floor measures) is compared with the spread of replays from measured window starts
(`Replayer.measured_state`, perturbed by their own standard errors) on probe windows of PROBE_S
started every PROBE_EVERY_S: a window length L keeps a group within SPREAD_MAX when the windowed
spread's RMS over [0, L] is within it. Groups that no window length keeps within SPREAD_MAX
(the joints of graph bags in the policy's grasp: 2-5x from the first command period on, the start
state's error shaking the stiff contacts) cannot be brought within it by windows and do not decide. The
recording is replayed windowed when the whole replay lets a group that windows can keep within
noise exceed SPREAD_MAX; the window is the longest L (in BIN_S steps) that keeps every such group
within SPREAD_MAX, at least AUTO_MIN_S, the shortest over the recordings replayed windowed."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..transforms import wxyz_to_xyzw
from .replay import EngineParams, Replayer

SPREAD_MAX = 1.5        # x noise floor: the default limit (analyze passes its UNEXPLAINED_RATIO, the
                        # multiple of the noise above which a group is "not explained")
PROBE_S = 2.0           # s: probe windows' length (the longest window the choice can give)
PROBE_EVERY_S = 0.5     # s: a probe window starts every this along each recording
BIN_S = 0.05            # s: the spread curve's resolution (one command period)
WINDOW_MIN_S = 0.05     # s: the shortest window the user may set (one command period)
AUTO_MIN_S = 0.5        # s: the shortest window the automatic choice gives: shorter windows re-synchronise
                        # away what an effect does to the velocities (a generated contact recording with a
                        # 30 ms actuation delay: 0.05 s windows fitted 22 ms, unnamed; 0.5 and 1 s windows
                        # 23.9 ms, named; the whole replay 24-26 ms)
N_PERTURB = 3


@dataclass
class Divergence:
    """Spread (RMS over perturbed replays, windows and channels, x the noise floor) per group at
    times since the replays' start, t[i] the end of bin i."""
    t: np.ndarray
    spread: dict[str, np.ndarray]
    starts: int                     # replays started per perturbation


def divergence(rep: Replayer, sigma: dict[str, np.ndarray], length_s: float | None, every_s: float = PROBE_EVERY_S,
               n: int = N_PERTURB, params: EngineParams | None = None, seed: int = 0) -> Divergence:
    """Replays of `length_s` (None: the whole recording from its initial state) started at every
    `every_s` along the recording from the measured state there (the first from the replay's
    initial state), each once as measured and n times perturbed by the start's own uncertainty
    (Replayer.perturb); the perturbed ones' difference from the nominal one at each grid sample,
    per group ("q": 16 joints, "obj": position and orientation), over the noise floors `sigma`
    (fit.Problem.sigma), RMS per BIN_S since the start."""
    dt = rep.dt
    if length_s is None or int(round(length_s / dt)) >= rep.nstep:
        L, starts = rep.nstep, np.array([0])
    else:
        L = max(1, int(round(length_s / dt)))
        starts = np.arange(0, rep.nstep - L + 1, max(1, int(round(every_s / dt))))
    nom, sig, warm = [rep.state0], [None], [rep.warmstart]
    for k in starts[1:]:
        s, g, w = rep.measured_state(int(k))
        nom.append(s), sig.append(g), warm.append(w)
    rng = np.random.default_rng(seed)
    init = np.stack([np.array(nom)] + [np.array([rep.perturb(s, g, rng) for s, g in zip(nom, sig)]) for _ in range(n)])
    p = params or EngineParams()
    m = rep.model_for(p)
    st = rep.rollout_windows([m] * (n + 1), False, init, [rep.control(p.act_delay)] * (n + 1), starts, L, np.array(warm))
    ix = rep.idx
    parts = {"q": (st[1:, :, :, 1 + ix.qpos_hand] - st[:1, :, :, 1 + ix.qpos_hand]) / sigma["q"]}
    if rep.rec.has_object and "obj" in sigma:
        a = 1 + ix.obj_qpos
        dp = st[1:, :, :, a:a + 3] - st[:1, :, :, a:a + 3]
        q0 = np.broadcast_to(st[:1, :, :, a + 3:a + 7], dp.shape[:-1] + (4,)).reshape(-1, 4)
        q1 = st[1:, :, :, a + 3:a + 7].reshape(-1, 4)
        dr = (Rotation.from_quat(wxyz_to_xyzw(q1)) * Rotation.from_quat(wxyz_to_xyzw(q0)).inv()).as_rotvec()
        parts["obj"] = np.concatenate([dp, dr.reshape(dp.shape)], -1) / sigma["obj"]
    nb = max(1, int(round(BIN_S / dt)))
    nbins = L // nb
    spread = {g: np.sqrt(np.mean(x[:, :, :nbins * nb] ** 2, axis=(0, 1, 3)).reshape(nbins, nb).mean(1))
              for g, x in parts.items()}
    return Divergence(t=dt * nb * np.arange(1, nbins + 1), spread=spread, starts=len(starts))


@dataclass
class Choice:
    window_s: float | None               # None: the whole recording
    mode: str                            # "whole" / "windowed"
    how: str                             # "auto" / "set"
    reason: str
    measured: dict = field(default_factory=dict)

    def line(self) -> str:
        w = "whole recording" if self.window_s is None else f"windowed, {self.window_s:.2f} s windows"
        names, n = self.measured.get("windowed"), self.measured.get("n")
        if self.window_s is not None and names is not None and n:
            w += f" ({len(names)} of {n} recordings)"
        return f"replay: {w} ({self.how}: {self.reason})"


def choose(reps: list[Replayer], sigma: dict[str, np.ndarray], limit: float = SPREAD_MAX) -> Choice:
    """The automatic choice (see the module's docstring), from the recordings' own replays. The
    Choice's window applies to the recordings in measured["windowed"]; the others keep the whole
    replay (apply it with `apply`)."""
    measured: dict = {"limit": limit, "recordings": {}, "n": len(reps)}
    lengths = {}
    for rep in reps:
        name = rep.rec.name
        if rep.sim_start:
            measured["recordings"][name] = {"sim_start": True, "window_s": None}
            continue
        whole = divergence(rep, sigma, None)
        W = {g: float(np.sqrt(np.mean(s ** 2))) for g, s in whole.spread.items()}
        probe = divergence(rep, sigma, PROBE_S)
        nb = len(probe.t)
        E = {g: np.sqrt(np.cumsum(s ** 2) / np.arange(1, nb + 1)) for g, s in probe.spread.items()}
        keepable = [g for g in E if (E[g] <= limit).any()]     # some window keeps these within the limit
        need = [g for g in keepable if W[g] > limit]           # and the whole replay does not
        row = {"sim_start": False, "whole_spread": W, "probe_first_bin": {g: float(E[g][0]) for g in E},
               "probe_rms_at": {f"{t:.2f}": {g: float(E[g][k]) for g in E} for k, t in enumerate(probe.t)
                                if k % max(1, int(round(0.25 / BIN_S))) == max(1, int(round(0.25 / BIN_S))) - 1},
               "decides": need, "window_s": None}
        if need:
            # a window of length L spreads by E(L), its RMS over [0, L]: the longest L within the limit
            ok = np.all([E[g] <= limit for g in need], axis=0)
            within = float(probe.t[np.flatnonzero(ok)[-1]]) if ok.any() else 0.0
            lengths[name] = max(AUTO_MIN_S, within)
            row["window_s"], row["within_s"] = lengths[name], within
        measured["recordings"][name] = row
    if not lengths:
        worst = [(n, max(r["whole_spread"].values())) for n, r in measured["recordings"].items() if not r["sim_start"]]
        why = ("every recording starts at the simulator's start" if not worst else
               "the whole replay keeps every group that windows could keep within noise within "
               f"{limit:g}x noise")
        return Choice(None, "whole", "auto", why, measured)
    w = min(lengths.values())
    min_within = min(measured["recordings"][n]["within_s"] for n in lengths)
    measured["windowed"] = sorted(lengths)
    n_whole = len(reps) - len(lengths)
    g = sorted({x for n in lengths for x in measured["recordings"][n]["decides"]})
    peak = max(measured["recordings"][n]["whole_spread"][x] for n in lengths for x in g)
    why = (f"the whole replay's reproducibility spread reaches {peak:.1f}x noise in {'/'.join(g)}; replays from measured "
           f"window starts stay within {limit:g}x for {min_within:.2f} s" + (" (the probe's length)" if min_within >= PROBE_S - 1e-9 else "")
           + (f", windows at least {AUTO_MIN_S:g} s" if w > min_within + 1e-9 else "")
           + (f"; {n_whole} other recording(s) replayed whole" if n_whole else ""))
    return Choice(w, "windowed", "auto", why, measured)


def apply(reps: list[Replayer], choice: Choice) -> None:
    """Sets every replay's window: the Choice's window on the recordings it names (all when set by
    the user), the whole recording on the others."""
    names = choice.measured.get("windowed")
    for rep in reps:
        rep.set_window(choice.window_s if names is None or rep.rec.name in names else None)


def parse_replay(value) -> str | float:
    """"auto", "whole" or a window length in seconds (> 0, finite); anything else is a ValueError
    with one line."""
    if isinstance(value, str):
        v = value.strip().lower()
        if v in ("auto", "whole"):
            return v
        try:
            value = float(v)
        except ValueError:
            raise ValueError(f"--replay must be auto, whole or a window length in seconds, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise ValueError(f"--replay window must be a positive number of seconds, got {value!r}")
    if value < WINDOW_MIN_S:
        raise ValueError(f"--replay window {value:g} s is shorter than one command period ({WINDOW_MIN_S:g} s)")
    return float(value)


def fixed(value: str | float) -> Choice:
    """The user's choice (parse_replay's value)."""
    if value == "whole":
        return Choice(None, "whole", "set", "--replay whole")
    return Choice(float(value), "windowed", "set", f"--replay {float(value):g}")
