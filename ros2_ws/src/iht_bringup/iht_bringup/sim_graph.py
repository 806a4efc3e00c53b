"""sim_graph: run the simulated graph as separate processes, supervise it, stop it cleanly.

    sim_graph [--episode-s 20 | --duration 30] [--object cylinder] [--tilt 0] [--mode tactile|raw]
              [--checkpoint PATH] [--overlay PATH] [--record] [--viewer] [--out runs/sim_graph/<stamp>]
              [--param node.name:=value ...]

Options are checked before anything starts (a non-positive duration, a tilt outside the scene's
range, an unknown object, a missing checkpoint or overlay, an output folder that already holds a
bag: one line naming the option, exit code 2). Then sim_node, binarizer_node (raw mode),
policy_node, recorder_node and viewer_node (when asked for) start from their installed
executables with their parameter files (graph.sim_graph). sim_node holds its time at 0
(start_on_request) until every listener hears both sim_node and policy_node (the supervisor's own
subscriptions are matched with their publishers, the recorder logs "recording <topic>", the
viewer "viewing the graph"); then the supervisor calls sim_node's ~/start. The policy cannot act
before the simulation publishes its inputs, so everything that measures the episode hears its
first samples and the policy's first action. A process that exits while the graph runs stops the
graph with its exit code and its last error line.

The episode starts at the policy's first action: the stamp of the first /policy/action message
(the supervisor checks that it heard the policy's ramp commands before it, and, with --record,
that the bag's first /policy/action has the same stamp). It ends after `--episode-s` seconds of
policy time (the paper's episode is 400 steps = 20 s) or `--duration` wall seconds. Then every
process gets SIGINT, SIGTERM after `--stop-timeout`, SIGKILL after that. Prints the object's
displacement along the translation axis (world +y) and the paper's metrics over the episode's
poses, with --record the bag's metrics over the same window and plots (tactile_iht.eval), and a
last line that says what happened ("moved X cm, then dropped at t s" / "moved X cm, held to the
end"). summary.json is strict JSON (NaN and infinities are null).

Exit code 0 = the graph ran and stopped cleanly, the episode's start and poses are complete and,
with --record, the bag holds what the recorder wrote: a bag whose metadata.yaml, MCAP summary,
indexes, records and the recorder's closing line disagree on the message counts
(tactile_iht.io.verify_bag) is an ERROR line and exit code 1, as is a start or a pose stream the
supervisor cannot vouch for. With --wire, a driver fault during the episode is an error unless
it was injected (--fault); a feedback fault that follows a pause of the world's own position
reports (wire_world_node's diagnostics: the simulator did not keep real time) is said to be that,
with exit code 3: the run measured the machine, not the graph.

--wire runs the robot's graph instead (graph.hardware_graph: reskin_node, binarizer_node,
allegro_node with its 300 Hz PD over CAN, policy_node; + recorder, viewer) against the same world
at the wire level (sim_bridge wire_world_node: the Allegro V4 emulator on python-can
udp_multicast, the ReSkin board on a pty, motion capture on /object/pose), inside a private
network namespace (wire_graph). Wall time; the world is held until ~/start (wire_world_node).

--replay BAG runs a recording's commands again in policy_node's place (replay_node: the bag's
/sim/joint_target, else its /allegro/joint_cmd, with their stamps), with the recording's labels
(object, tilt, seed, mode) from sim_node's start, lockstep and as fast as possible (sim_node's
command_timing "stamp": each command acts from the step at its stamp), until the recording's last
joint state (and 1 s of wall time on, so that the recorder has caught up); with --overlay the
simulator runs with that overlay and with --record the replay is a bag to compare (python -m
tactile_iht.mismatch ... --graph-check, docs/mismatch.md).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


import numpy as np

from .graph import NodeProc, claim_domain, dds_env, sim_graph, utc_stamp
from . import wire_graph

STARTUP_TIMEOUT_S = 90.0
SUPERVISOR_NICE = 10
"""The supervisor's listener yields the CPU to the graph (it cost 17 % of a core in a wire run,
beside policy_node's 19 %); the nodes it starts keep their own scheduling."""
DISCOVERY_SETTLE_S = 0.5
"""Wall seconds between the listeners' readiness and the world's start (the writers' side of discovery)."""
REPLAY_DRAIN_S = 1.0
"""--replay: wall seconds the graph runs on after the supervisor heard the recording's end."""
EXIT_WORLD_STALLED = 3
"""--wire: a driver's feedback fault that the world's own pause explains (wire_graph.world_stall_behind)."""
MAX_POSE_GAP_S = 0.05   # one control step: a longer gap in the poses means they were lost, not late


@dataclass
class Running:
    proc: NodeProc
    popen: subprocess.Popen
    log_path: Path


def log_tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


_ERROR_LINE = re.compile(r"\[(error|fatal)\]|\b(ERROR|FATAL)\b|^\s*\w[\w.]*(Error|Exception)\b|\berror:", re.I)


def last_error_line(path: Path) -> str:
    """The last line of a node's log that reports an error (rclpy's [ERROR], run_node's [error],
    a traceback's exception line), else its last line; the log's first line (the command) is
    never the answer."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines()[1:] if ln.strip()]
    except OSError:
        return f"(no log at {path})"
    for ln in reversed(lines):
        if _ERROR_LINE.search(ln):
            return ln
    return lines[-1] if lines else "(the log is empty)"


class GraphCrashed(RuntimeError):
    pass


class Supervisor:
    """Start, watch and stop a list of node processes; logs go to <log_dir>/<name>.log."""

    def __init__(self, procs: list[NodeProc], log_dir: Path, env: dict | None = None, echo=print,
                 loopback_dds: bool = True):
        self.procs, self.log_dir, self.echo = procs, Path(log_dir), echo
        self.env = dict(os.environ if env is None else env)
        self.env.update(dds_env(loopback_dds, self.env))   # DDS on this machine; sockets on 127.0.0.1
        self.env["PYTHONUNBUFFERED"] = "1"
        self.running: list[Running] = []
        self.warnings: list[str] = []   # what went wrong without losing anything (summary.json)

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{name}.log"

    def start(self, procs: list[NodeProc] | None = None) -> None:
        """Start `procs` (default: every process not started yet)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        started = {r.proc.name for r in self.running}
        for p in (self.procs if procs is None else procs):
            if p.name in started:
                continue
            if not p.is_installed():
                raise FileNotFoundError(f"{p.package}/{p.executable} is not installed ({p.executable_path()}); "
                                        "run `source scripts/bootstrap.sh` (colcon build) first")
            log = self.log_path(p.name)
            f = open(log, "w")
            cmd = p.command()
            f.write("# " + " ".join(cmd) + "\n")
            f.flush()
            # Own process group: a Ctrl-C in the terminal reaches only the supervisor, which then
            # stops the children in order.
            popen = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
            f.close()
            self.running.append(Running(p, popen, log))
            self.echo(f"[sim_graph] started {p.name} (pid {popen.pid}), log {log}")

    def check(self) -> None:
        """Raise GraphCrashed naming the first process that has exited, with its last error line."""
        for r in self.running:
            rc = r.popen.poll()
            if rc is not None:
                raise GraphCrashed(f"{r.proc.name} exited with code {rc} while the graph was running: "
                                   f"{last_error_line(r.log_path)} (log {r.log_path})")

    STOP_LAST = ("recorder_node",)
    """Stopped after every other process has exited: the recorder takes the others' last messages,
    and its DDS teardown does not run beside theirs (a fresh-clone CI run had recorder_node hang in
    rclpy's destroy_node, after it had closed its bag, while the rest of the graph stopped)."""

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """Stop every live process: first all but STOP_LAST (in the reverse order of the graph's
        list, whatever order they were started in), then STOP_LAST; each stage SIGINT, then
        SIGTERM, then SIGKILL. Before a SIGKILL, the process's Python stacks (SIGUSR1,
        iht_ros.rosutil.run_node) and, when gdb is installed, its native stacks go to its log.
        Returns name -> exit code (negative = killed by that signal), in the graph's order."""
        order = {p.name: i for i, p in enumerate(self.procs)}
        ranked = sorted(self.running, key=lambda r: order.get(r.proc.name, len(order)))
        self._stop([r for r in ranked if r.proc.name not in self.STOP_LAST], timeout_s)
        self._stop([r for r in ranked if r.proc.name in self.STOP_LAST], timeout_s)
        return {r.proc.name: r.popen.poll() for r in ranked}

    def _stop(self, ranked: list[Running], timeout_s: float) -> None:
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            live = [r for r in reversed(ranked) if r.popen.poll() is None]
            if not live:
                break
            if sig != signal.SIGINT:
                self.echo(f"[sim_graph] {', '.join(r.proc.name for r in live)} still running: sending {sig.name}")
            if sig == signal.SIGKILL:
                for r in live:
                    try:
                        r.popen.send_signal(signal.SIGUSR1)
                    except ProcessLookupError:
                        pass
                time.sleep(0.5)
                for r in live:
                    native_stacks(r.popen.pid, r.log_path)
                self.echo(f"[sim_graph] stacks of {', '.join(r.proc.name for r in live)} at the end of their logs in {self.log_dir}")
            for r in live:
                try:
                    r.popen.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + wait_s
            for r in live:
                try:
                    r.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass


NATIVE_STACKS_TIMEOUT_S = 30.0


def native_stacks(pid: int, log_path: Path) -> bool:
    """Append every thread's native backtrace of process `pid` (gdb, attached in batch mode) to
    `log_path`: where a hung C call (a DDS teardown) waits, which Python's stacks cannot show.
    False (and nothing written) without gdb or when gdb cannot attach in time."""
    import shutil
    gdb = shutil.which("gdb")
    if gdb is None:
        return False
    try:
        r = subprocess.run([gdb, "-p", str(pid), "-batch", "-nx", "-q", "-ex", "thread apply all bt"],
                           capture_output=True, text=True, timeout=NATIVE_STACKS_TIMEOUT_S)
    except (subprocess.TimeoutExpired, OSError):
        return False
    with open(log_path, "a") as f:
        f.write(f"# native stacks (gdb -p {pid}):\n{r.stdout}{r.stderr}")
    return r.returncode == 0 and "Thread" in r.stdout


def parse_overrides(items: list[str]) -> dict[str, dict[str, str]]:
    """['policy_node.ramp_s:=1.0', ...] -> {'policy_node': {'ramp_s': '1.0'}}."""
    out: dict[str, dict[str, str]] = {}
    for it in items:
        key, sep, value = it.partition(":=")
        node, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise ValueError(f"--param must look like node_name.parameter:=value, got {it!r}")
        out.setdefault(node, {})[name] = value
    return out


# ------------------------------------------------------------------------------------- options
def _number(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def _positive(unit: str):
    def parse(text: str) -> float:
        v = _number(text)
        if v <= 0:
            raise argparse.ArgumentTypeError(f"must be > 0 {unit}, got {text}")
        return v
    return parse


def _tilt(text: str) -> float:
    from tactile_iht.sim.scene import MAX_TILT_DEG   # the scene's range, one definition
    v = _number(text)
    if not -MAX_TILT_DEG <= v <= MAX_TILT_DEG:
        raise argparse.ArgumentTypeError(f"must be in [-{MAX_TILT_DEG:g}, {MAX_TILT_DEG:g}] degrees "
                                         f"(the scene's hand tilt), got {text}")
    return v


def _real_time_factor(text: str) -> float:
    v = _number(text)
    if not 0.0 <= v <= 100.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 100] sim s per wall s (0 = as fast as possible), got {text}")
    return v


def _object(text: str) -> str:
    from tactile_iht.sim.objects import get_object
    try:
        get_object(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sim_graph", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episode-s", type=_positive("s"), default=20.0,
                    help="policy seconds (sim time from the policy's first action) to run; > 0, default 20 (400 steps)")
    ap.add_argument("--duration", type=_positive("s"), default=None, help="wall seconds to run instead of one episode (> 0)")
    ap.add_argument("--object", type=_object, default="cylinder",
                    help="sim object (cylinder, cylinder_train, hammer, screwdriver, bottle)")
    ap.add_argument("--tilt", type=_tilt, default=0.0, help="hand tilt, degrees in [-45, 45] (+ = translation uphill)")
    ap.add_argument("--mode", choices=("tactile", "raw"), default="tactile", help="raw also runs binarizer_node")
    ap.add_argument("--seed", type=_seed, default=0)
    ap.add_argument("--checkpoint", default="", help="policy checkpoint; default: the packaged s3_axis.pt")
    ap.add_argument("--overlay", default="",
                    help="mismatch overlay YAML for sim_node (python -m tactile_iht.mismatch -> overlay.yaml)")
    ap.add_argument("--replay", default="", metavar="BAG",
                    help="replay BAG's commands instead of running the policy (its labels set object, tilt, seed, mode)")
    ap.add_argument("--real-time-factor", type=_real_time_factor, default=1.0, help="sim s per wall s, in [0, 100]")
    ap.add_argument("--fast", action="store_true",
                    help="as fast as possible in lockstep with the policy (real_time_factor 0, sim_node and policy_node lockstep)")
    ap.add_argument("--record", action="store_true", help="run recorder_node (bag in <out>/bag) and evaluate it")
    ap.add_argument("--viewer", action="store_true", help="run viewer_node (rerun recording in <out>/viewer.rrd)")
    ap.add_argument("--out", default=None,
                    help="output folder (logs, summary.json, bag, plots); default runs/sim_graph/<UTC time>, new for each run. "
                         "A folder that already holds a bag is refused")
    ap.add_argument("--param", action="append", default=[], metavar="NODE.NAME:=VALUE", help="extra parameter for one node")
    ap.add_argument("--no-loopback-dds", dest="loopback_dds", action="store_false",
                    help="do not load the loopback-only Fast DDS profile (iht_bringup/config/fastdds_loopback.xml): "
                         "the graph's DDS sockets then listen on every interface (discovery stays LOCALHOST)")
    w = ap.add_argument_group("wire level (--wire): the robot's graph against the simulated devices")
    w.add_argument("--wire", action="store_true",
                   help="run graph.hardware_graph (reskin_node, binarizer_node, allegro_node, policy_node) against "
                        "wire_world_node (CAN + serial emulators of the same world), in a private network namespace")
    w.add_argument("--can-interface", choices=("udp_multicast", "socketcan"), default="udp_multicast",
                   help="python-can interface of the emulated hand and allegro_node")
    w.add_argument("--can-channel", default="239.74.163.2", help="multicast group (udp_multicast) or CAN interface name")
    w.add_argument("--can-port", type=int, default=43113, help="udp_multicast port")
    w.add_argument("--reskin-link", default="", help="path of the emulated board's serial link (reskin_node's port); "
                                                       "default <out>/reskin0")
    w.add_argument("--fault", action="append", default=[], metavar="DEVICE:KIND@T:ARG",
                   help="a device fault T s after the physics starts: reskin:unplug@8:1, can:stall@12:0.2, "
                        "can:foreign@16:0, can:freeze@5:0.15 (the world itself stops running; tactile_iht.hw.wire_world)")
    ap.add_argument("--stop-timeout", type=_positive("s"), default=10.0, help="seconds from SIGINT to SIGTERM")
    ap.add_argument("--startup-timeout", type=_positive("s"), default=STARTUP_TIMEOUT_S,
                    help="wall seconds for the listeners to receive the simulation, and again for the policy to start acting")
    return ap


def make_graph(a: argparse.Namespace, out: Path) -> list[NodeProc]:
    extra = parse_overrides(a.param)
    wire = getattr(a, "wire", False)
    replay = getattr(a, "replay", "")
    known = set(wire_graph.WIRE_NODES) if wire else {"sim_node", "binarizer_node", "policy_node" if not replay else "replay_node",
                                                       "recorder_node", "viewer_node"}
    bad = sorted(set(extra) - known)
    if bad:
        raise ValueError(f"--param names unknown node(s) {bad}; nodes of the {'wire' if wire else 'sim'} graph: {sorted(known)}")
    if wire:
        return wire_graph.make_wire_graph(a, out, extra, f"object={a.object},tilt_deg={a.tilt:g},seed={a.seed},mode=wire")
    sim = {"object": a.object, "tilt_deg": float(a.tilt), "seed": int(a.seed), "start_on_request": True,
           "real_time_factor": 0.0 if a.fast else float(a.real_time_factor), **({"lockstep": True} if a.fast else {}),
           **({"overlay": str(Path(a.overlay).resolve())} if a.overlay else {}),
           **({"command_timing": "stamp", "lockstep": True, "real_time_factor": 0.0} if replay else {}),
           **extra.get("sim_node", {})}
    policy = {**({"checkpoint": str(Path(a.checkpoint).resolve())} if a.checkpoint else {}),
              **({"lockstep": True} if a.fast else {}), **extra.get("policy_node", {})}
    labels = f"object={a.object},tilt_deg={a.tilt:g},seed={a.seed},mode={a.mode}"
    recorder = {"output": str(out / "bag"), "labels": labels, **extra.get("recorder_node", {})}
    viewer = {"rrd_path": str(out / "viewer.rrd"), "scene_object": a.object, **extra.get("viewer_node", {})}
    procs = sim_graph(a.mode, record=a.record, viewer=a.viewer, sim=sim, policy=policy, recorder=recorder,
                      viewer_params=viewer, binarizer=extra.get("binarizer_node"))
    if replay:   # the recording's commands in the policy's place
        from .graph import SIM_GRAPH_PARAMS
        rp = NodeProc("replay_node", "iht_bringup", "replay_node", [("iht_bringup", "replay_node.yaml"), ("iht_bringup", SIM_GRAPH_PARAMS)],
                      {"bag": str(Path(replay).resolve()), **extra.get("replay_node", {})})
        procs = [rp if p.name == "policy_node" else p for p in procs]
    return procs


def apply_replay_labels(a: argparse.Namespace) -> dict:
    """--replay: the recording's labels (object, tilt_deg, seed, mode) set the scene (they win over
    the options); returns them. ValueError naming the bag when it cannot be read or has no commands."""
    from tactile_iht.io import BagError, read_bag
    from tactile_iht import constants as C
    if a.wire:
        raise ValueError("--replay: the wire level cannot replay (its drivers keep wall time)")
    try:
        bag = read_bag(a.replay, topics=[C.TOPIC_JOINT_CMD])
    except (BagError, OSError) as e:
        raise ValueError(f"--replay {a.replay}: {e}") from e
    labels = dict(bag.labels)
    if labels.get("object"):
        a.object = _object(labels["object"])
    if labels.get("tilt_deg") is not None:
        a.tilt = _tilt(labels["tilt_deg"])
    if labels.get("seed") is not None:
        a.seed = _seed(labels["seed"])
    if labels.get("mode") in ("tactile", "raw"):
        a.mode = labels["mode"]
    a.fast = True
    return labels


def check_options(a: argparse.Namespace) -> None:
    """What argparse cannot check alone, before anything starts: ValueError / FileNotFoundError
    with one line naming the option."""
    if a.wire:
        if a.fast:
            raise ValueError("--fast: the wire level runs in real time only (the drivers keep wall time)")
        wire_graph.check_wire_options(a)
        from tactile_iht.hw.wire_world import parse_faults
        parse_faults(a.fault)
    elif a.fault:
        raise ValueError("--fault needs --wire (device faults happen at the wire level)")
    if getattr(a, "replay", ""):
        apply_replay_labels(a)
    if a.overlay:
        from tactile_iht.sim.overlay import load_overlay
        load_overlay(a.overlay)  # a missing or malformed overlay fails here
    if getattr(a, "replay", ""):
        pass   # no policy
    elif a.checkpoint and not Path(a.checkpoint).is_file():
        raise FileNotFoundError(f"--checkpoint {a.checkpoint}: no such file")
    elif not a.checkpoint:
        from translation_policy.ramp import default_checkpoint_path
        if not default_checkpoint_path().is_file():
            raise FileNotFoundError(f"the packaged policy {default_checkpoint_path()} is not there yet; "
                                    "pass --checkpoint PATH (tactile_iht.policy.make_test_checkpoint makes a test one)")
    make_graph(a, Path(a.out or "."))   # --param syntax and node names
    if a.out:
        bag = Path(a.out) / "bag"
        if a.record and bag.exists():
            raise ValueError(f"--out {a.out}: the bag folder {bag} already exists (a bag is never overwritten); "
                             "give another --out, or none for a new runs/sim_graph/<UTC time>")


def new_run_dir(root: Path = Path("runs") / "sim_graph") -> Path:
    """runs/sim_graph/<UTC time>, made here; a second run in the same second gets <UTC time>-2, ..."""
    stamp = utc_stamp()
    root.mkdir(parents=True, exist_ok=True)
    for k in range(1, 1000):
        path = root / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"no free run folder for {root / stamp}")


def strict_json(value):
    """A copy of value that json.dumps(..., allow_nan=False) accepts: NaN and infinities become
    None (null), numpy scalars and arrays plain numbers and lists, paths strings."""
    if isinstance(value, dict):
        return {str(k): strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return strict_json(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def write_json(path: Path, value) -> None:
    path.write_text(json.dumps(strict_json(value), indent=2, allow_nan=False))


# ----------------------------------------------------------------------------------------- run
def wait_for_listeners(sup: Supervisor, monitor, a: argparse.Namespace, timeout_s: float) -> None:
    """Block until everything that measures the episode hears both sim_node and policy_node,
    while sim_node holds its time at 0 (start_on_request: no samples yet, so the policy cannot
    act): the supervisor's own /object/pose, /allegro/joint_cmd and /policy/action subscriptions
    are matched with their publishers, recorder_node has found them ("recording <topic> [...]")
    and viewer_node is set up ("viewing the graph"). Discovery alone decides when; on this
    machine a node started a moment ago was sometimes heard seconds later. Raises GraphCrashed
    if a process exits or the time runs out."""
    from tactile_iht import constants as C

    def in_log(name: str, text: str):
        return lambda: text in (sup.log_path(name).read_text(errors="replace") if sup.log_path(name).exists() else "")

    action = () if getattr(a, "replay", "") else (C.TOPIC_POLICY_ACTION,)   # a replay has no policy
    needs = {f"the supervisor's {t}": (lambda t=t: monitor.publisher_count(t) > 0)
             for t in (C.TOPIC_OBJECT_POSE, C.TOPIC_JOINT_CMD) + action}
    if a.record:
        held = () if getattr(a, "wire", False) else (C.TOPIC_JOINT_TARGET,)   # sim_node's; the replay needs its t = 0
        for t in (C.TOPIC_OBJECT_POSE, C.TOPIC_JOINT_STATES, C.TOPIC_JOINT_CMD) + action + held:
            needs[f"recorder_node's {t}"] = in_log("recorder_node", f"recording {t} [")
    if a.viewer:
        needs["viewer_node's set-up"] = in_log("viewer_node", "viewing the graph")
    t_end = time.monotonic() + timeout_s
    while True:
        sup.check()
        waiting = [what for what, ok in needs.items() if not ok()]
        if not waiting:
            # What the listeners show is their readers' side of each match; a publisher may learn
            # of a reader a moment later and send its first messages to nobody (a fresh-clone CI
            # run: the bag's first /policy/action 0.75 s, the supervisor's 0.60 s, --fast).
            t_settle = time.monotonic() + DISCOVERY_SETTLE_S
            while time.monotonic() < t_settle:
                sup.check()
                time.sleep(0.05)
            return
        if time.monotonic() > t_end:
            raise GraphCrashed(f"the listeners did not hear sim_node and policy_node within {timeout_s:g} s "
                               f"(still waiting for {', '.join(waiting)}); see the logs in {sup.log_dir}")
        time.sleep(0.05)


def start_simulation(sup: Supervisor, monitor, timeout_s: float, world: str = "sim_node") -> None:
    """Call the world's ~/start (std_srvs/Trigger): sim_node's time starts from 0; wire_world_node
    powers the hand on (its physics starts at the driver's first torque frame)."""
    from std_srvs.srv import Trigger
    client = monitor.node.create_client(Trigger, f"/{world}/start")
    try:
        t_end = time.monotonic() + timeout_s
        while not client.service_is_ready():
            sup.check()
            if time.monotonic() > t_end:
                raise GraphCrashed(f"{world}'s ~/start service did not appear within {timeout_s:g} s")
            time.sleep(0.05)
        future = client.call_async(Trigger.Request())   # answered through the monitor's executor thread
        while not future.done():
            sup.check()
            if time.monotonic() > t_end:
                raise GraphCrashed(f"{world} did not answer ~/start within {timeout_s:g} s")
            time.sleep(0.02)
        if not future.result().success:
            raise GraphCrashed(f"{world} refused ~/start: {future.result().message}")
    finally:
        monitor.node.destroy_client(client)


def supervise(sup: Supervisor, monitor, a: argparse.Namespace, out: Path, body, errors: list[str], echo=print
              ) -> tuple[int, str, dict[str, int], bool]:
    """Run body() (it starts the graph and returns why it ended) and stop the graph whatever happens;
    then name every process that did not exit 0 (in `errors`) and reindex the bag of a recorder
    that had to be killed. Returns (exit code, reason, exit codes, interrupted)."""
    code, reason, interrupted = 0, "", False
    try:
        reason = body()
    except GraphCrashed as e:
        echo(f"[sim_graph] ERROR: {e}\n[sim_graph] stopping the graph")
        errors.append(str(e))
        code = 1
    except KeyboardInterrupt:
        echo("[sim_graph] interrupted: stopping the graph")
        interrupted = True
        code = 130
    finally:
        codes = sup.stop(a.stop_timeout)
        monitor.stop()
    echo(f"[sim_graph] {reason or 'stopped'}; exit codes: " + ", ".join(f"{n}={c}" for n, c in codes.items()))
    hung = teardown_hang(codes, sup.log_path("recorder_node")) if a.record else None
    if hung:
        sup.warnings.append(hung)
        echo(f"[sim_graph] WARNING: {hung}")
    unclean = {n: c for n, c in codes.items() if c not in (0, None) and not (hung and n == "recorder_node")}
    if unclean and code == 0:
        echo(f"[sim_graph] ERROR: not every process stopped cleanly: {unclean}")
        code = 1
    for n, c in unclean.items():
        if any(e.startswith(f"{n} exited with code") for e in errors):
            continue   # named when it stopped the graph
        line = f"{n} exited with code {c}: {last_error_line(sup.log_path(n))}"
        errors.append(line)
        echo(f"[sim_graph] ERROR: {line}")
    if a.record and (codes.get("recorder_node") or 0) < 0 and not hung:
        errors += recover_killed_bag(out / "bag", echo)
    return code, reason, codes, interrupted


def isolate_domain(echo=print) -> tuple[int, object]:
    """The graph's own ROS_DOMAIN_ID (graph.claim_domain), set in this process's environment before
    its first DDS participant (its listener) and so in every node's. The handle holds the claim."""
    domain = claim_domain()
    os.environ["ROS_DOMAIN_ID"] = str(domain[0])
    echo(f"[sim_graph] ROS_DOMAIN_ID {domain[0]}: " + ("from the environment" if domain[1] is None else
         "this graph's own on this machine (set ROS_DOMAIN_ID to choose; ros2 tools need it to see the graph)"))
    return domain


def run_replay(a: argparse.Namespace, echo=print) -> int:
    """--replay: the graph with replay_node in the policy's place, until sim_node's poses reach the
    recording's last joint-state stamp; with --record the bag is checked. summary.json says what ran."""
    from .graph_monitor import GraphMonitor
    from tactile_iht import constants as C
    from tactile_iht.io import read_bag
    check_options(a)
    src = read_bag(a.replay, topics=[C.TOPIC_JOINT_STATES])
    t_end = float(src.joints(C.TOPIC_JOINT_STATES).stamp_ns[-1]) * 1e-9
    out = Path(a.out) if a.out else new_run_dir()
    out.mkdir(parents=True, exist_ok=True)
    procs = make_graph(a, out)
    os.environ.update(dds_env(a.loopback_dds))
    domain = isolate_domain(echo)
    monitor = GraphMonitor("sim_graph_supervisor", keep_joints=False, depth=5000, nice=SUPERVISOR_NICE,
                           topics=(C.TOPIC_OBJECT_POSE, C.TOPIC_JOINT_CMD)).start()
    sup = Supervisor(procs, out / "logs", echo=echo, loopback_dds=a.loopback_dds)
    errors: list[str] = []

    def replay() -> str:
        sup.start()
        wait_for_listeners(sup, monitor, a, a.startup_timeout)
        start_simulation(sup, monitor, a.startup_timeout)
        echo(f"[sim_graph] replaying {a.replay} ({a.object}, tilt {a.tilt:g} deg, seed {a.seed}, {a.mode}"
             f"{', overlay ' + a.overlay if a.overlay else ''}) up to sim time {t_end:.3f} s")
        last, t_last = -1.0, time.monotonic()
        while True:
            time.sleep(0.05)
            sup.check()
            now_s = monitor.last_stamp(C.TOPIC_OBJECT_POSE) if monitor.count(C.TOPIC_OBJECT_POSE) else -1.0
            if now_s >= t_end:
                # The recorder hears the same streams on its own subscriptions, behind this
                # listener (a CI run stopped here lost the bag's last 5 joint states and 4 poses):
                # the graph runs on past the end (lockstep: the world soon waits for commands the
                # recording does not have) while it catches up.
                t_drain = time.monotonic() + REPLAY_DRAIN_S
                while time.monotonic() < t_drain:
                    time.sleep(0.05)
                    sup.check()
                return f"replay reached the recording's end ({t_end:.3f} s)"
            if now_s > last:
                last, t_last = now_s, time.monotonic()
            elif time.monotonic() - t_last > a.startup_timeout:
                raise GraphCrashed(f"the replay stalled at sim time {last:.3f} s for {a.startup_timeout:g} s")

    code, reason, codes, _ = supervise(sup, monitor, a, out, replay, errors, echo)
    if a.record and code != 130:
        bag_errors = check_bag(out / "bag", out / "logs" / "recorder_node.log") if (out / "bag").exists() else ["no bag written"]
        for e in bag_errors:
            echo(f"[sim_graph] ERROR: bag {out / 'bag'}: {e}")
        errors += bag_errors
    if errors and code == 0:
        code = 1
    write_json(out / "summary.json", {"replay": str(a.replay), "ros_domain_id": domain[0], "overlay": a.overlay or None, "object": a.object,
                                      "tilt_deg": a.tilt, "seed": a.seed, "mode": a.mode, "t_end_s": t_end,
                                      "reason": reason, "exit_codes": codes, "errors": errors, "warnings": sup.warnings,
                                      "out": str(out)})
    echo(f"[sim_graph] wrote {out / 'summary.json'}" + (f"; bag {out / 'bag'}" if a.record else ""))
    return code


def run(a: argparse.Namespace, echo=print) -> int:
    from .graph_monitor import GraphMonitor
    from tactile_iht import constants as C
    if getattr(a, "replay", ""):
        return run_replay(a, echo)
    check_options(a)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
    else:
        out = new_run_dir()
    procs = make_graph(a, out)
    os.environ.update(dds_env(a.loopback_dds))   # this process's own listener too, before its first DDS participant
    domain = isolate_domain(echo)
    monitor = GraphMonitor("sim_graph_supervisor", keep_joints=False, depth=5000, nice=SUPERVISOR_NICE,
                           topics=(C.TOPIC_OBJECT_POSE, C.TOPIC_JOINT_CMD, C.TOPIC_POLICY_ACTION)).start()
    sup = Supervisor(procs, out / "logs", echo=echo, loopback_dds=a.loopback_dds)
    errors: list[str] = []

    def episode() -> str:
        t_start = None
        t_up = time.monotonic()
        sup.start()
        wait_for_listeners(sup, monitor, a, a.startup_timeout)
        world = wire_graph.WORLD if a.wire else "sim_node"
        start_simulation(sup, monitor, a.startup_timeout, world)
        echo(f"[sim_graph] every listener hears {world} and policy_node: simulation started "
             f"({time.monotonic() - t_up:.1f} s after the processes)")
        t_wall0 = t_policy0 = time.monotonic()
        while True:
            time.sleep(0.05)
            sup.check()
            now = time.monotonic()
            if t_start is None and monitor.count(C.TOPIC_POLICY_ACTION):
                # The episode starts at the policy's first action: the stamp of its first
                # /policy/action (best-effort delivery keeps a writer's order).
                t_start = monitor.first_stamp(C.TOPIC_POLICY_ACTION)
                echo(f"[sim_graph] policy acting from sim time {t_start:.2f} s (its first {C.TOPIC_POLICY_ACTION})")
            if a.duration is not None:
                if now - t_wall0 >= a.duration:
                    return f"duration {a.duration:g} s reached"
            elif t_start is not None and monitor.last_stamp(C.TOPIC_OBJECT_POSE) >= t_start + a.episode_s:
                # (pose stamps, not /clock: the displacement is measured on the poses received)
                return f"episode of {a.episode_s:g} s of policy time done"
            if t_start is None and now - t_policy0 > a.startup_timeout:
                raise GraphCrashed(f"the policy did not start acting within {a.startup_timeout:g} s of the simulation's start; "
                                   f"policy_node's last line: {last_error_line(sup.log_path('policy_node'))}")

    code, reason, codes, interrupted = supervise(sup, monitor, a, out, episode, errors, echo)
    t_start = monitor.first_stamp(C.TOPIC_POLICY_ACTION) if monitor.count(C.TOPIC_POLICY_ACTION) else None
    t_end = t_start + a.episode_s if t_start is not None and a.duration is None and reason else None
    summary: dict = {"policy_first_action_s": t_start, "episode_end_s": t_end, "ros_domain_id": domain[0]}
    if t_start is not None:
        heard = monitor.first_stamp(C.TOPIC_JOINT_CMD)
        if not heard < t_start:
            # Without the policy's commands from before its first action, the first action
            # heard may not be the policy's first (a subscription matched late).
            errors.append(f"the supervisor heard policy_node's commands only from {heard:.3f} s, not before the first "
                          f"action it received ({t_start:.3f} s): it cannot tell that this was the policy's first action")
            echo(f"[sim_graph] ERROR: {errors[-1]}")
        summary.update(summarize(monitor.pose_array(), t_start, t_end))
        if summary.get("pose_error") and a.record and not interrupted:
            # The live listener is best effort (on a loaded machine it missed 0.3-1.8 s of poses
            # in 5 of 5 fast demos beside six training processes); the verified bag is the record,
            # and its evaluation below checks that its poses cover the episode.
            echo(f"[sim_graph] note: {summary['pose_error']}; the metrics come from the bag")
        elif summary.get("pose_error"):
            errors.append(summary["pose_error"])
            echo(f"[sim_graph] ERROR: {summary['pose_error']}")
    world_stalled = None
    summary.update(exit_codes=codes, warnings=sup.warnings, reason=reason, object=a.object, tilt_deg=a.tilt, mode="wire" if a.wire else a.mode, out=str(out))
    pm = summary.get("policy_metrics")
    if pm:
        echo(f"[sim_graph] object displacement along the translation axis (world +y): "
             f"{summary['displacement_m'] * 1e3:+.1f} mm (max {summary['max_displacement_m'] * 1e3:+.1f} mm) "
             f"over {summary['policy_time_s']:.1f} s of policy time")
        echo(f"[sim_graph] metrics from the policy's first action (paper): success {pm['success']}, "
             f"max distance {pm['max_distance_m'] * 100:.2f} cm, average velocity {pm['avg_velocity_m_s'] * 100:.3f} cm/s")
    elif t_start is None:
        echo("[sim_graph] no object displacement: the policy never acted")
    bag_metrics = None
    if a.record and not interrupted and t_start is None:
        # nothing to evaluate, but a bag that was written must still hold what it says
        bag_errors = check_bag(out / "bag", out / "logs" / "recorder_node.log") if (out / "bag").exists() else []
        for e in bag_errors:
            echo(f"[sim_graph] ERROR: bag {out / 'bag'}: {e}")
        summary.update(metrics=None, bag_errors=bag_errors, bag_first_action_s=None)
        errors += bag_errors
    elif a.record and not interrupted:
        bag_metrics, bag_errors, bag_start = evaluate(out, a, echo, t_start, t_end, heard=monitor.pose_array()[:, 0])
        summary.update(metrics=bag_metrics, bag_errors=bag_errors, bag_first_action_s=bag_start)
        errors += bag_errors
        if a.wire:   # what the drivers reported during the run: faults, stale inputs, recoveries
            events = wire_graph.device_events(out / "bag", t_start)
            summary["device_events"] = events
            for e in events:
                echo(f"[sim_graph] {e['status']}: {e['level']} at {e['t_s']:+.2f} s: {e['message']}")
            # inside the episode only: after its end the graph is being stopped, and a driver whose
            # device (the world) stopped first reports the loss
            t_len = (t_end - t_start) if t_end is not None and t_start is not None else float("inf")
            faults = [e for e in events if e["level"] == "ERROR" and 0.0 <= e["t_s"] <= t_len]
            pauses = wire_graph.world_pauses(out / "bag", t_start)
            summary["world_pauses"] = [{"t_s": t, "ms": ms} for t, ms in pauses]
            stalls = [(f, ms) for f in faults if (ms := wire_graph.world_stall_behind(f, pauses)) is not None]
            if stalls:
                f, ms = stalls[0]
                world_stalled = (f"the world paused the hand's position reports for {ms:.0f} ms near {f['t_s']:+.2f} s "
                                 f"of the episode, and {f['status']} faulted as its watchdog must ({f['message']}): "
                                 f"the simulator did not keep real time (this machine overloaded, or a can:freeze fault), "
                                 f"so this run measures the machine, not the graph (exit code {EXIT_WORLD_STALLED})")
                errors.append(world_stalled)
                echo(f"[sim_graph] ERROR: {world_stalled}")
            elif faults and not a.fault:   # injected faults are the point of such a run; others are not
                errors.append(f"{faults[0]['status']} reported ERROR at {faults[0]['t_s']:+.2f} s of the episode: "
                              f"{faults[0]['message']}")
                echo(f"[sim_graph] ERROR: {errors[-1]}")
    if world_stalled and code == 0:
        code = EXIT_WORLD_STALLED
    if errors and code == 0:
        code = 1
    summary["errors"] = errors
    result = bag_metrics or pm   # the verified bag is the record; the live listener is best effort
    summary["result"] = result_line(result, summary.get("policy_time_s")) if result else None
    write_json(out / "summary.json", summary)
    echo(f"[sim_graph] wrote {out / 'summary.json'}")
    if summary["result"]:
        echo(f"[sim_graph] result: {summary['result']}" + (" (with errors above)" if errors else ""))
    return code


def result_line(m: dict, policy_time_s: float | None = None) -> str:
    """What happened, in words: "moved X cm, then dropped at t s" or "moved X cm, held to the end"."""
    moved = f"moved {m['max_distance_m'] * 100:.2f} cm"
    if m.get("dropped"):
        return f"{moved}, then dropped at {m['drop_time_s']:.2f} s"
    span = policy_time_s if policy_time_s is not None else m.get("duration_s")
    return f"{moved}, held to the end" + (f" ({span:.1f} s of policy time)" if span is not None and math.isfinite(span) else "")


def pose_gap(stamps: np.ndarray, t_start: float, t_end: float | None) -> str | None:
    """Where pose stamps (sorted, inside the episode) leave the episode [t_start, t_end] (t_end
    None = to the last pose) uncovered for more than MAX_POSE_GAP_S: at its start, inside it or at
    its end; None when they cover it."""
    edges = np.concatenate([[t_start], stamps, [] if t_end is None else [t_end]])
    gaps = np.diff(edges)
    if not len(gaps) or gaps.max() <= MAX_POSE_GAP_S:
        return None
    k = int(np.argmax(gaps))
    return (f"a gap of {gaps[k]:.3f} s from {edges[k]:.3f} to {edges[k + 1]:.3f} s inside the episode "
            f"[{t_start:.3f}, {(stamps[-1] if t_end is None else t_end):.3f}] s")


def summarize(poses: np.ndarray, t_start: float, t_end: float | None) -> dict:
    """Displacement and the paper's metrics over the poses stamped in [t_start, t_end] (t_end
    None = to the last pose). The poses must cover the window: none missing at its start, inside
    it or (with t_end) at its end for more than MAX_POSE_GAP_S, else 'pose_error' says where and
    there are no metrics (a late or broken pose stream would give a wrong start or a false drop)."""
    if len(poses) == 0:
        return {"displacement_m": None, "pose_error": "the supervisor received no object pose"}
    # Arrival order is not stamp order (best-effort delivery, a sim that re-sends its latest
    # samples while it waits in lockstep): everything below is in stamp order.
    poses = poses[np.argsort(poses[:, 0], kind="stable")]
    hi = np.inf if t_end is None else t_end + 1e-9
    run = poses[(poses[:, 0] >= t_start - 1e-9) & (poses[:, 0] <= hi)]
    if len(run) == 0:
        return {"displacement_m": None, "pose_error": f"the supervisor received no object pose from the policy's first "
                                                      f"action at {t_start:.3f} s on"}
    gap = pose_gap(run[:, 0], t_start, t_end)
    if gap:
        return {"displacement_m": None, "pose_error": f"the supervisor's object poses have {gap}: no metrics from them"}
    dy = run[:, 2] - run[0, 2]  # world +y is the translation axis (constants: world frame)
    out = {"displacement_m": float(dy[-1]), "max_displacement_m": float(dy.max()),
           "policy_time_s": float(run[-1, 0] - t_start), "start_pos": run[0, 1:].tolist(), "end_pos": run[-1, 1:].tolist()}
    from tactile_iht.eval.metrics import translation_metrics   # the evaluation's one implementation
    out["policy_metrics"] = translation_metrics(run[:, 0], run[:, 1:4]).as_dict()
    return out


def recorder_closing_count(log_path: Path) -> int | None:
    """The message total of recorder_node's closing line ("bag closed: <path> (N messages: ...)"), or None."""
    try:
        m = re.findall(r"\[recorder_node\] bag closed: .* \((\d+) messages: ", log_path.read_text(errors="replace"))
    except OSError:
        return None
    return int(m[-1]) if m else None


def teardown_hang(codes: dict[str, int], recorder_log: Path) -> str | None:
    """The warning for a recorder that was killed after it had closed its bag (its closing line is
    in its log): it hung in the middleware's teardown (rclpy's destroy_node, rcl's shutdown), and
    nothing it recorded is lost; the bag is checked against that closing line like any other
    (check_bag). None when the recorder exited by itself, or was killed before its bag was closed
    (then its bag is reindexed: recover_killed_bag)."""
    code = codes.get("recorder_node")
    if code is None or code >= 0 or recorder_closing_count(recorder_log) is None:
        return None
    return (f"recorder_node hung in the middleware's teardown after it had closed its bag and was killed "
            f"(exit code {code}); nothing recorded is lost; its Python and native stacks are at the end of {recorder_log}")


def recover_killed_bag(bag: Path, echo=print) -> list[str]:
    """recorder_node was killed (it did not stop within --stop-timeout): make its bag readable by
    standard tools (tactile_iht.io.reindex: the complete records kept, metadata.yaml written) and
    say so. Returns the error lines (a killed recorder loses what it had not flushed)."""
    from tactile_iht.io import BagError
    from tactile_iht.io.reindex import reindex_bag
    if not bag.exists():
        return []
    try:
        result = reindex_bag(bag)
    except BagError as e:
        line = f"recorder_node was killed and its bag {bag} cannot be reindexed: {e}"
    else:
        line = (f"recorder_node was killed; the messages it had not flushed are lost; reindexed: {result.line()}")
    echo(f"[sim_graph] ERROR: {line}")
    return [line]


def check_bag(bag: Path, recorder_log: Path | None = None) -> list[str]:
    """Every count disagreement of a finished bag (tactile_iht.io.verify_bag), plus the
    recorder's closing line against metadata.yaml when the log has one. [] = consistent."""
    from tactile_iht.io import BagError, verify_bag
    try:
        errors = verify_bag(bag)
    except BagError as e:
        return [str(e)]
    said = recorder_closing_count(recorder_log) if recorder_log is not None else None
    meta = bag / "metadata.yaml"
    if said is not None and meta.exists():
        import yaml
        total = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {}).get("message_count")
        if total != said:
            errors.append(f"recorder_node's closing line says {said} messages, metadata.yaml {total}")
    return errors


def lost_in_recording(bag_stamps: np.ndarray, heard: np.ndarray | None, t_start: float, t_end: float | None) -> bool:
    """The bag's largest pose gap in the episode is one the recording made: the supervisor heard
    poses inside it, and with them the gap closes to at most MAX_POSE_GAP_S. A gap that stays
    longer in what the supervisor heard is the world's own pause (reported as such), even when the
    recorder also lost a pose at its edge (a 0.2 s freeze left a 0.203 s gap in a fresh-clone run)."""
    if heard is None or not len(heard):
        return False
    edges = np.concatenate([[t_start], bag_stamps, [] if t_end is None else [t_end]])
    k = int(np.argmax(np.diff(edges)))
    a, b = edges[k], edges[k + 1]
    inside = np.sort(heard[(heard > a + 1e-9) & (heard < b - 1e-9)])
    return bool(len(inside)) and float(np.diff(np.concatenate([[a], inside, [b]])).max()) <= MAX_POSE_GAP_S


def evaluate(out: Path, a: argparse.Namespace, echo=print, t_start: float | None = None,
             t_end: float | None = None, heard: np.ndarray | None = None) -> tuple[dict | None, list[str], float | None]:
    """The bag's consistency check, its start, metrics and plots (tactile_iht.eval). Returns
    (metrics, errors, the bag's first /policy/action stamp). A bag that does not hold what the
    recorder counted is an error, never a note; so is a bag whose first /policy/action is not the
    supervisor's t_start, or that did not hear the policy before it (then it may lack the start).
    The metrics are over [t_start, t_end] (the episode) when t_start is given; heard: the stamps
    of the poses the supervisor received (a bag that lacks poses it heard lost them)."""
    from tactile_iht import constants as C
    bag = out / "bag"
    if not bag.exists():
        echo(f"[sim_graph] ERROR: no bag at {bag}: recorder_node wrote nothing")
        return None, [f"no bag at {bag}"], None
    errors = check_bag(bag, out / "logs" / "recorder_node.log")
    if errors:
        echo(f"[sim_graph] ERROR: bag {bag} does not hold what recorder_node wrote: {'; '.join(errors)}")
    from tactile_iht.eval.bags import evaluate_bag
    from tactile_iht.io import BagError
    try:
        ev = evaluate_bag(bag, object_name=a.object, tilt_deg=a.tilt, plots_dir=out / "plots", start_s=t_start, end_s=t_end)
    except BagError as e:
        echo(f"[sim_graph] ERROR: bag {bag} cannot be evaluated: {e}")
        return None, errors + [str(e)], None
    acts = ev.bag.series.get(C.TOPIC_POLICY_ACTION)
    cmds = ev.bag.series.get(C.TOPIC_JOINT_CMD)
    bag_start = float(acts.stamp.min()) if acts is not None and len(acts) else None
    start_error = None
    if t_start is not None:
        if bag_start is None:
            start_error = f"bag {bag} has no {C.TOPIC_POLICY_ACTION}: it lacks the policy's first action at {t_start:.3f} s"
        elif abs(bag_start - t_start) > 1e-6:
            start_error = (f"the bag's first {C.TOPIC_POLICY_ACTION} is stamped {bag_start:.3f} s, the supervisor's "
                           f"{t_start:.3f} s: the two disagree on the policy's first action")
        elif cmds is None or not len(cmds) or not cmds.stamp.min() < t_start:
            start_error = (f"bag {bag} holds no {C.TOPIC_JOINT_CMD} from before the policy's first action: "
                           "the recorder may have heard the policy late")
    if start_error:
        errors.append(start_error)
        echo(f"[sim_graph] ERROR: {start_error}")
    elif t_start is not None:   # a hole in the bag's poses: its metrics would cover part of the episode
        poses = ev.bag.series.get(C.TOPIC_OBJECT_POSE)
        st = np.sort(poses.stamp) if poses is not None else np.zeros(0)
        st = st[(st >= t_start - 1e-9) & (st <= (np.inf if t_end is None else t_end + 1e-9))]
        gap = pose_gap(st, t_start, t_end)
        if gap and lost_in_recording(st, heard, t_start, t_end):
            errors.append(f"bag {bag}: its object poses have {gap}: samples lost on their way to the recorder; "
                          "its metrics cover part of the episode only")
            echo(f"[sim_graph] ERROR: {errors[-1]}")
    m = ev.rollout.metrics
    window = ("from the policy's first action" if t_start is not None else "from the recorder's start, ramp included")
    echo(f"[sim_graph] bag {bag} metrics {window} (paper): success {m.success}, max distance {m.max_distance_m * 100:.2f} cm, "
         f"average velocity {m.avg_velocity_m_s * 100:.3f} cm/s; plots: {', '.join(str(p) for p in ev.plots)}")
    for p in ev.problems:
        # damage and count mismatches are in the ERROR line above; the rest are notes
        if not (p.startswith("partial:") or "metadata.yaml says" in p or "metadata.yaml is missing" in p):
            echo(f"[sim_graph] bag note: {p}")
    return m.as_dict(), errors, bag_start


def main(argv: list[str] | None = None) -> int:
    from tactile_iht.signals import stop_on_sigint
    stop_on_sigint()
    try:
        a = build_parser().parse_args(argv)
    except SystemExit as e:   # argparse: --help (0) or one error line naming the option (2)
        return int(e.code or 0)
    try:
        if a.wire and not wire_graph.in_netns():
            check_options(a)   # refused here, before the namespace exists
            return wire_graph.reexec_in_netns(list(sys.argv[1:] if argv is None else argv))
        return run(a)
    except (ValueError, FileNotFoundError) as e:
        print(f"[sim_graph] error: {e}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
