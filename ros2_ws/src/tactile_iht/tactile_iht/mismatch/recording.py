"""A recording as plain arrays (the analysis never touches bags), with the input checks that turn
bad recordings into clear messages instead of confident wrong answers.

Streams (times in seconds on one clock, SI units, joints in CAN order = constants.JOINT_NAMES):
- commands: t_cmd (M,), q_cmd (M, 16) rad, the 20 Hz targets as received.
- joint states: t_js (N,), q (N, 16) rad, qd (N, 16) rad/s, effort (N, 16) N*m (NaN = absent).
- object pose (optional): t_pose (K,), obj_pos (K, 3) m world, obj_quat (K, 4) wxyz.
- raw tactile (optional): t_tac (L,), field (L, 16, 3) tesla (baseline removed, magnetometer axes).
"""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numpy as np

from .. import constants as C
from ..sim.sensor_effects import MocapNoise
from ..transforms import wxyz_to_xyzw

MIN_DURATION_S = 4.0
# the object must move this much relative to the (fixed) hand for object-side effects to be
# identifiable: 95th percentile of the displacement from / rotation about the median pose. Set
# above what the project's scripted grasp + excitation moves the cylinder (8-12 mm, 3-10 deg in
# the benchmark), where mass, COM offset and internal mass were not identified (docs/mismatch.md)
OBJ_MOVE_MIN_M = 0.020
OBJ_ROT_MIN_RAD = 0.26    # 15 deg
WEAK = "weakly excited: "  # excitation_report prefix: the effect is fitted, but not trusted as a stand-in
MAX_GAP_S = 0.25          # a larger hole in a stream is a clock jump or a dropout, not jitter
START_WINDOW_S = 0.25     # the object's speed at the start: a line fit through its first 0.25 s
START_SIGMA_FALLBACK_M = MocapNoise.pos_std_m  # m: mocap noise assumed when the start has fewer than 4 poses
START_SPEED_MAX = 5e-4    # m/s: a faster object at the start gets a warning (if the fit is 4 se above zero)


class RecordingError(ValueError):
    """The recording cannot be analysed; the message says what is wrong and what was expected."""


@dataclass
class Recording:
    name: str
    t_cmd: np.ndarray
    q_cmd: np.ndarray
    t_js: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    joint_names: tuple[str, ...] = C.JOINT_NAMES
    t_pose: np.ndarray | None = None
    obj_pos: np.ndarray | None = None
    obj_quat: np.ndarray | None = None
    t_tac: np.ndarray | None = None
    field: np.ndarray | None = None
    meta: dict = dc_field(default_factory=dict)

    @property
    def has_object(self) -> bool:
        return self.t_pose is not None and len(self.t_pose) > 0

    @property
    def has_tactile(self) -> bool:
        return self.t_tac is not None and len(self.t_tac) > 0

    @property
    def duration(self) -> float:
        return float(self.t_js[-1] - self.t_js[0]) if len(self.t_js) > 1 else 0.0

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        arrays = {k: getattr(self, k) for k in ("t_cmd", "q_cmd", "t_js", "q", "qd", "effort", "t_pose",
                                                 "obj_pos", "obj_quat", "t_tac", "field") if getattr(self, k) is not None}
        np.savez_compressed(path, joint_names=np.array(self.joint_names), name=np.array(self.name),
                            meta=np.array(repr(self.meta)), **arrays)
        return path if path.suffix == ".npz" else path.with_suffix(path.suffix + ".npz")

    @staticmethod
    def load(path: str | Path) -> "Recording":
        import ast
        z = np.load(path, allow_pickle=False)
        get = lambda k: z[k] if k in z.files else None
        missing = [k for k in ("t_cmd", "q_cmd", "t_js", "q") if k not in z.files]
        if missing:
            raise RecordingError(f"{path}: missing streams {missing} (need joint commands and joint states)")
        n = len(z["t_js"])
        nan = np.full((n, z["q"].shape[1]), np.nan)
        return Recording(name=str(z["name"]) if "name" in z.files else Path(path).stem,
                         t_cmd=z["t_cmd"], q_cmd=z["q_cmd"], t_js=z["t_js"], q=z["q"],
                         qd=get("qd") if get("qd") is not None else nan,
                         effort=get("effort") if get("effort") is not None else nan,
                         joint_names=tuple(str(s) for s in z["joint_names"]) if "joint_names" in z.files else C.JOINT_NAMES,
                         t_pose=get("t_pose"), obj_pos=get("obj_pos"), obj_quat=get("obj_quat"),
                         t_tac=get("t_tac"), field=get("field"),
                         meta=ast.literal_eval(str(z["meta"])) if "meta" in z.files else {})


def trim_to_commands(rec: Recording) -> Recording:
    """The part of a recording that its commands cover, with a note for each cut (rec.meta["notes"]):
    - the lead before the first command, when the commands are sent ones (/allegro/joint_cmd: the
      recorder starts before the policy acts, and what the hand held before is not in the bag; a
      simulator's /sim/joint_target starts with the target it held from t = 0 and is kept whole);
    - the tail more than one command period after the last command (the policy stopped, the
      graph went on recording).
    Every stream is cut to the same window. Mutates and returns rec."""
    notes = rec.meta.setdefault("notes", [])
    if len(rec.t_cmd) == 0 or len(rec.t_js) == 0:
        return rec
    lo, hi = float(rec.t_js[0]), float(rec.t_js[-1])
    start = lo
    if rec.meta.get("command_source") != C.TOPIC_JOINT_TARGET and rec.t_cmd[0] > lo + 1.0 / C.PD_HZ:
        start = float(rec.t_cmd[0])
        notes.append(f"trimmed the first {start - lo:.3f} s (before the first command: what the hand held then is "
                     "not in the recording)")
    end = hi
    if hi > rec.t_cmd[-1] + 1.0 / C.POLICY_HZ:
        end = float(rec.t_cmd[-1] + 1.0 / C.POLICY_HZ)
        notes.append(f"trimmed the last {hi - end:.3f} s (after the last command at {rec.t_cmd[-1] - lo:.3f} s: the "
                     "policy had stopped)")
    if start == lo and end == hi:
        return rec
    for t_name, arrays in (("t_js", ("q", "qd", "effort")), ("t_pose", ("obj_pos", "obj_quat")), ("t_tac", ("field",))):
        t = getattr(rec, t_name)
        if t is None:
            continue
        keep = (t >= start - 1e-9) & (t <= end + 1e-9)
        setattr(rec, t_name, t[keep])
        for a in arrays:
            if getattr(rec, a) is not None:
                setattr(rec, a, getattr(rec, a)[keep])
    return rec


def _check_times(name: str, stream: str, t: np.ndarray, nominal_hz: float, warnings: list[str] | None = None) -> None:
    """Raise on a clock jump or a gap; a gap in the commands (warnings given) is a held target: the
    driver holds the last one (and sim_node its PD target), as the replay's zero-order hold does."""
    if t.ndim != 1 or len(t) < 2:
        raise RecordingError(f"{name}: stream {stream} has {len(t)} samples; need at least 2")
    if not np.all(np.isfinite(t)):
        raise RecordingError(f"{name}: stream {stream} has non-finite timestamps")
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if len(back):
        k = back[0]
        raise RecordingError(f"{name}: clock jump in {stream}: timestamp goes from {t[k]:.4f} s to {t[k + 1]:.4f} s "
                             f"at sample {k + 1} (times must increase); split the recording at the jump")
    gaps = np.flatnonzero(dt > max(MAX_GAP_S, 5.0 / nominal_hz))
    if len(gaps) and warnings is not None:
        warnings.append(f"{name}: {stream} pauses {len(gaps)} time(s) (longest {dt[gaps].max():.3f} s, first after "
                        f"t = {t[gaps[0]] - t[0]:.3f} s): the last target is held there, as the hand's driver does")
        return
    if len(gaps):
        k = gaps[0]
        raise RecordingError(f"{name}: clock jump or dropout in {stream}: {dt[k]:.3f} s without samples after "
                             f"t = {t[k] - t[0]:.3f} s (nominal {nominal_hz:g} Hz, tolerated gap {MAX_GAP_S} s); "
                             "split the recording there")


def validate(rec: Recording, min_duration: float = MIN_DURATION_S) -> list[str]:
    """Raise RecordingError for a recording that cannot be analysed; return warnings otherwise."""
    warnings: list[str] = []
    names = tuple(rec.joint_names)
    if names != C.JOINT_NAMES:
        missing = [n for n in C.JOINT_NAMES if n not in names]
        extra = [n for n in names if n not in C.JOINT_NAMES]
        if missing or extra:
            raise RecordingError(f"{rec.name}: joint names do not match the contract: missing {missing}, "
                                 f"unexpected {extra}; expected {list(C.JOINT_NAMES)} (Allegro CAN order)")
    for nm, arr, width in (("q_cmd", rec.q_cmd, 16), ("q", rec.q, 16)):
        if arr.ndim != 2 or arr.shape[1] != width:
            raise RecordingError(f"{rec.name}: {nm} must have shape (N, 16), got {arr.shape}")
    if len(rec.t_cmd) != len(rec.q_cmd) or len(rec.t_js) != len(rec.q):
        raise RecordingError(f"{rec.name}: timestamps and values differ in length")
    warnings += [f"{rec.name}: {n}" for n in rec.meta.get("notes", [])]
    _check_times(rec.name, rec.meta.get("command_source", C.TOPIC_JOINT_CMD), rec.t_cmd, C.POLICY_HZ, warnings)
    _check_times(rec.name, C.TOPIC_JOINT_STATES, rec.t_js, C.PD_HZ)
    if rec.has_object:
        _check_times(rec.name, C.TOPIC_OBJECT_POSE, rec.t_pose, C.MOCAP_HZ)
    if rec.has_tactile:
        _check_times(rec.name, C.TOPIC_RESKIN_RAW, rec.t_tac, C.RESKIN_HZ)
    bad = ~np.isfinite(rec.q)
    if bad.mean() > 0.05:
        cols = sorted({C.JOINT_NAMES[j] for j in np.flatnonzero(bad.any(0))})
        raise RecordingError(f"{rec.name}: {100 * bad.mean():.0f} % of joint positions are missing (joints {cols})")
    if not np.all(np.isfinite(rec.q_cmd)):
        raise RecordingError(f"{rec.name}: joint commands contain non-finite values")
    dur = rec.duration
    if dur < min_duration:
        raise RecordingError(f"{rec.name}: recording too short: {dur:.2f} s of joint states; need >= {min_duration:g} s "
                             "(record >= 20 s of excitation: multisine/chirp per joint with reversals and holds)")
    if rec.has_object:
        v, se = start_speed(rec)
        if v > START_SPEED_MAX and v > 4 * se:
            warnings.append(
                f"{rec.name}: the object is moving at {1e3 * v:.1f} mm/s (+-{1e3 * se:.1f}) when the recording starts: a replay "
                "starts it from a pose known only to the mocap noise, and in contact that makes the simulation's "
                "joints and object non-reproducible (the reproducibility floor), which limits what object effects "
                "can be named; record instead from a settled grasp: start the recorder while the hand holds the "
                "object still (>= 0.5 s at rest before the first command, e.g. the policy's settle phase), or cut "
                "the recording where the object is at rest")
    lo, hi = rec.t_js[0], rec.t_js[-1]
    if rec.t_cmd[0] > lo + 0.5 or rec.t_cmd[-1] < hi - 1.0:
        warnings.append(f"commands cover {rec.t_cmd[0] - lo:+.2f}..{rec.t_cmd[-1] - lo:+.2f} s of the joint-state span; "
                        "outside it the last command is held")
    return warnings


def excitation_report(rec: Recording) -> dict[str, str]:
    """Effects that this recording cannot identify, with the motion that would fix it.
    {effect name: reason}. Empty = every library effect is excitable in principle."""
    out: dict[str, str] = {}
    qc = rec.q_cmd
    amp = np.nanstd(qc, axis=0)
    moving = amp > 0.02
    qd = np.gradient(rec.q, rec.t_js, axis=0)
    rev = [int(np.sum(np.diff(np.sign(qd[np.abs(qd[:, j]) > 0.05, j])) != 0)) for j in range(16)]
    if not moving.any():
        msg = ("commands are (nearly) constant (std < 0.02 rad on every joint): nothing dynamic is identifiable; "
               "record a multisine/chirp per joint (0.1-0.3 rad, 0.2-3 Hz) with reversals and holds")
        for e in ("actuation_delay", "sensor_delay", "torque_scale", "coulomb", "viscous", "backlash"):
            out[e] = msg
    else:
        still = [C.JOINT_NAMES[j] for j in np.flatnonzero(~moving)]
        if still:
            out["per_joint"] = f"joints {still} barely move (std < 0.02 rad): their friction/gain/backlash are unidentifiable"
        if max(rev) < 4:
            out["backlash"] = "fewer than 4 velocity reversals on every joint; add direction reversals at several speeds"
            out["coulomb"] = out["backlash"]
    spread = np.ptp(rec.q, axis=0)
    if np.all(spread < 0.3):
        out["tilt"] = ("joint configurations span < 0.3 rad on every joint: a gravity-direction change looks like a "
                       "constant offset; move through several finger poses (or hold >= 3 hand orientations)")
    if rec.has_object:
        disp, rot = object_motion(rec)
        if disp < OBJ_MOVE_MIN_M and rot < OBJ_ROT_MIN_RAD:
            msg = (WEAK + f"the object barely moves relative to the hand (95 % of the pose samples within {1e3 * disp:.1f} mm "
                   f"and {np.degrees(rot):.1f} deg of the median pose; a grasp-only recording): its mass, centre of mass and "
                   "internal mass hardly change the streams, and whole-hand or contact effects (tilt, contact friction) can "
                   f"stand in for them; lift, tilt and shake the grasped object (>= {1e3 * OBJ_MOVE_MIN_M:.0f} mm, "
                   f">= {np.degrees(OBJ_ROT_MIN_RAD):.0f} deg, reversals at 1-4 Hz) or press and release it on the pad")
            for e in ("object_mass", "com_offset", "internal_mass"):
                out[e] = msg
    if not rec.has_object:
        for e in ("object_mass", "com_offset", "internal_mass", "contact_friction"):
            out[e] = f"no {C.TOPIC_OBJECT_POSE} stream: object effects need the object pose (mocap)"
        out["actuation_vs_sensor_delay"] = ("joint streams alone cannot separate a command delay from a joint-sensor "
                                            "delay (a time-invariant system shifts either way); record the object pose or tactile too")
    if not rec.has_tactile:
        for e in ("taxel_crosstalk", "sensor_hysteresis", "drift", "saturation"):
            out[e] = f"no {C.TOPIC_RESKIN_RAW} stream: tactile sensor effects need the raw field"
    elif float(np.nanstd(rec.field)) < 1e-7:
        for e in ("taxel_crosstalk", "sensor_hysteresis", "saturation"):
            out[e] = "the tactile field hardly varies (palm never loaded/unloaded); press and release objects on the pad"
    return out


def _start_line(rec: Recording, window: float):
    """Least-squares line through the object's positions in the first `window` seconds:
    (coefficients (2, 3): value at the first pose and velocity, residuals, design matrix), or None
    with fewer than 4 samples."""
    p, t = np.asarray(rec.obj_pos, float), np.asarray(rec.t_pose, float)
    use = (t <= t[0] + window) & np.all(np.isfinite(p), axis=1)
    if use.sum() < 4:
        return None
    X = np.stack([np.ones(use.sum()), t[use] - t[0]], 1)
    coef, *_ = np.linalg.lstsq(X, p[use], rcond=None)
    return coef, p[use] - X @ coef, X


def start_speed(rec: Recording, window: float = START_WINDOW_S) -> tuple[float, float]:
    """(m/s, m/s): the object's speed when the recording starts, from a least-squares line through
    its positions in the first `window` seconds, and the standard error of one axis' slope (the
    speed's, once the speed is well above it). Fewer than 4 samples: (0, inf)."""
    line = _start_line(rec, window)
    if line is None:
        return 0.0, float("inf")
    coef, r, X = line
    s2 = float(np.sum(r ** 2)) / (3 * (len(r) - 2))
    se_axis = np.sqrt(s2 * np.linalg.inv(X.T @ X)[1, 1])
    return float(np.linalg.norm(coef[1])), float(se_axis)


def initial_position_uncertainty(rec: Recording, median_window: float | None) -> np.ndarray:
    """(3,) m: per axis, how far the replay's initial object position may be from the true one.
    The replay takes the median of the poses in the first `median_window` seconds (None: the first
    pose). Its error is the median's noise (1.2533 sigma / sqrt(n), sigma from the scatter about
    the start line) and, for an object that is creeping, the lag of a median over a moving object
    (velocity times the median time after the first pose), added in quadrature."""
    line = _start_line(rec, START_WINDOW_S)
    if line is None:
        return np.full(3, START_SIGMA_FALLBACK_M)
    coef, r, _ = line
    sigma = np.sqrt(np.sum(r ** 2, axis=0) / (len(r) - 2))
    if median_window is None:
        return sigma
    t = np.asarray(rec.t_pose, float)
    first = t <= t[0] + median_window
    return np.hypot(1.2533 * sigma / np.sqrt(first.sum()), coef[1] * (np.median(t[first]) - t[0]))


def object_motion(rec: Recording) -> tuple[float, float]:
    """(m, rad): 95th percentile of the object's displacement and rotation from its median pose."""
    from scipy.spatial.transform import Rotation
    p = np.asarray(rec.obj_pos, float)
    ok = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(rec.obj_quat), axis=1)
    if ok.sum() < 2:
        return 0.0, 0.0
    p, qu = p[ok], np.asarray(rec.obj_quat, float)[ok]
    disp = float(np.percentile(np.linalg.norm(p - np.median(p, axis=0), axis=1), 95))
    R = Rotation.from_quat(wxyz_to_xyzw(qu))
    rot = float(np.percentile((R * R.mean().inv()).magnitude(), 95))
    return disp, rot
