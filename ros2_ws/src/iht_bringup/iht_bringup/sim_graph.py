"""sim_graph: run the simulated graph as separate processes, supervise it, stop it cleanly.

    sim_graph [--episode-s 20 | --duration 30] [--object cylinder] [--tilt 0] [--mode tactile|raw]
              [--checkpoint PATH] [--overlay PATH] [--record] [--viewer] [--out runs/sim_graph/<stamp>]
              [--param node.name:=value ...]

Starts sim_node, binarizer_node (raw mode), policy_node, and recorder_node / viewer_node when
asked for, from their installed executables with their parameter files (graph.sim_graph). A
process that exits while the graph runs stops the graph with its exit code and last log lines.
The run ends after `--episode-s` seconds of policy time (sim time from the policy's first
action; the paper's episode is 400 steps = 20 s) or `--duration` wall seconds. Then every process
gets SIGINT, SIGTERM after `--stop-timeout`, SIGKILL after that. Prints the object's
displacement along the translation axis (world +y); with --record, the bag's metrics and plots
(tactile_iht.eval). Exit code 0 = the graph ran and stopped cleanly and, with --record, the bag
holds what the recorder wrote: a bag whose metadata.yaml, MCAP summary, indexes, records and the
recorder's closing line disagree on the message counts (tactile_iht.io.verify_bag) is an ERROR
line and exit code 1.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path


import numpy as np

from .graph import NodeProc, sim_graph

STARTUP_TIMEOUT_S = 90.0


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


class GraphCrashed(RuntimeError):
    pass


class Supervisor:
    """Start, watch and stop a list of node processes; logs go to <log_dir>/<name>.log."""

    def __init__(self, procs: list[NodeProc], log_dir: Path, env: dict | None = None, echo=print):
        self.procs, self.log_dir, self.echo = procs, Path(log_dir), echo
        self.env = dict(os.environ if env is None else env)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # DDS stays on this machine
        self.env["PYTHONUNBUFFERED"] = "1"
        self.running: list[Running] = []

    def start(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for p in self.procs:
            if not p.is_installed():
                raise FileNotFoundError(f"{p.package}/{p.executable} is not installed ({p.executable_path()}); "
                                        "run `source scripts/bootstrap.sh` (colcon build) first")
            log = self.log_dir / f"{p.name}.log"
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
        """Raise GraphCrashed naming the first process that has exited."""
        for r in self.running:
            rc = r.popen.poll()
            if rc is not None:
                raise GraphCrashed(f"{r.proc.name} exited with code {rc} while the graph was running; "
                                   f"last lines of {r.log_path}:\n{log_tail(r.log_path)}")

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """SIGINT every live process (reverse start order), then SIGTERM, then SIGKILL. Returns
        name -> exit code (negative = killed by that signal)."""
        for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            live = [r for r in reversed(self.running) if r.popen.poll() is None]
            if not live:
                break
            if sig != signal.SIGINT:
                self.echo(f"[sim_graph] {', '.join(r.proc.name for r in live)} still running: sending {sig.name}")
            if sig == signal.SIGKILL:
                # Before killing it: its Python stacks into its log (tactile_iht.rosutil.run_node).
                for r in live:
                    try:
                        r.popen.send_signal(signal.SIGUSR1)
                    except ProcessLookupError:
                        pass
                time.sleep(0.5)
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
        return {r.proc.name: r.popen.poll() for r in self.running}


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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sim_graph", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episode-s", type=float, default=20.0, help="policy seconds (sim time) to run; default 20 (400 steps)")
    ap.add_argument("--duration", type=float, default=None, help="wall seconds to run instead of one episode")
    ap.add_argument("--object", default="cylinder", help="sim object (cylinder, cylinder_train, hammer, screwdriver, bottle)")
    ap.add_argument("--tilt", type=float, default=0.0, help="hand tilt, degrees (+ = translation uphill)")
    ap.add_argument("--mode", choices=("tactile", "raw"), default="tactile", help="raw also runs binarizer_node")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint", default="", help="policy checkpoint; default: the packaged s3_axis.pt")
    ap.add_argument("--overlay", default="",
                    help="mismatch overlay YAML for sim_node (python -m tactile_iht.mismatch -> overlay.yaml)")
    ap.add_argument("--real-time-factor", type=float, default=1.0, help="sim s per wall s")
    ap.add_argument("--fast", action="store_true",
                    help="as fast as possible in lockstep with the policy (real_time_factor 0, sim_node and policy_node lockstep)")
    ap.add_argument("--record", action="store_true", help="run recorder_node (bag in <out>/bag) and evaluate it")
    ap.add_argument("--viewer", action="store_true", help="run viewer_node (rerun recording in <out>/viewer.rrd)")
    ap.add_argument("--out", default=None, help="output folder (logs, summary.json, bag, plots); default runs/sim_graph/<UTC time>")
    ap.add_argument("--param", action="append", default=[], metavar="NODE.NAME:=VALUE", help="extra parameter for one node")
    ap.add_argument("--stop-timeout", type=float, default=10.0, help="seconds from SIGINT to SIGTERM")
    ap.add_argument("--startup-timeout", type=float, default=STARTUP_TIMEOUT_S, help="wall seconds for the policy to start acting")
    return ap


def make_graph(a: argparse.Namespace, out: Path) -> list[NodeProc]:
    extra = parse_overrides(a.param)
    known = {"sim_node", "binarizer_node", "policy_node", "recorder_node", "viewer_node"}
    bad = sorted(set(extra) - known)
    if bad:
        raise ValueError(f"--param names unknown node(s) {bad}; nodes of the sim graph: {sorted(known)}")
    sim = {"object": a.object, "tilt_deg": float(a.tilt), "seed": int(a.seed),
           "real_time_factor": 0.0 if a.fast else float(a.real_time_factor), **({"lockstep": True} if a.fast else {}),
           **({"overlay": str(Path(a.overlay).resolve())} if a.overlay else {}),
           **extra.get("sim_node", {})}
    policy = {**({"checkpoint": str(Path(a.checkpoint).resolve())} if a.checkpoint else {}),
              **({"lockstep": True} if a.fast else {}), **extra.get("policy_node", {})}
    labels = f"object={a.object},tilt_deg={a.tilt:g},seed={a.seed},mode={a.mode}"
    recorder = {"output": str(out / "bag"), "labels": labels, **extra.get("recorder_node", {})}
    viewer = {"rrd_path": str(out / "viewer.rrd"), "scene_object": a.object, **extra.get("viewer_node", {})}
    return sim_graph(a.mode, record=a.record, viewer=a.viewer, sim=sim, policy=policy, recorder=recorder,
                     viewer_params=viewer, binarizer=extra.get("binarizer_node"))


def run(a: argparse.Namespace, echo=print) -> int:
    from .graph_monitor import GraphMonitor
    from tactile_iht import constants as C
    from tactile_iht.sim.objects import get_object
    get_object(a.object)  # unknown objects fail here, before anything starts
    if a.overlay:
        from tactile_iht.mismatch.overlay import load_overlay
        load_overlay(a.overlay)  # so does a missing or malformed overlay
    if not a.checkpoint:
        from translation_policy.ramp import default_checkpoint_path
        if not default_checkpoint_path().is_file():
            raise FileNotFoundError(f"the packaged policy {default_checkpoint_path()} is not there yet; "
                                    "pass --checkpoint PATH (tactile_iht.policy.make_test_checkpoint makes a test one)")
    out = Path(a.out) if a.out else Path("runs") / "sim_graph" / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    out.mkdir(parents=True, exist_ok=True)
    procs = make_graph(a, out)
    monitor = GraphMonitor("sim_graph_supervisor", keep_joints=False).start()
    sup = Supervisor(procs, out / "logs", echo=echo)
    code, reason, t_run0 = 0, "", None
    t_wall0 = time.monotonic()
    interrupted = False
    try:
        sup.start()
        while True:
            time.sleep(0.05)
            sup.check()
            now = time.monotonic()
            if t_run0 is None and monitor.count(C.TOPIC_POLICY_ACTION) and monitor.count(C.TOPIC_OBJECT_POSE):
                # The episode starts at the first action the supervisor can also see poses for:
                # its pose subscription may be matched later than the policy's (DDS discovery),
                # and in --fast mode that can be seconds of sim time.
                with monitor.lock:
                    t_run0 = max(monitor.stamps[C.TOPIC_POLICY_ACTION][0], monitor.stamps[C.TOPIC_OBJECT_POSE][0])
                echo(f"[sim_graph] policy acting from sim time {t_run0:.2f} s")
            if a.duration is not None:
                if now - t_wall0 >= a.duration:
                    reason = f"duration {a.duration:g} s reached"
                    break
            elif t_run0 is not None and monitor.last_stamp(C.TOPIC_OBJECT_POSE) >= t_run0 + a.episode_s:
                # (pose stamps, not /clock: the displacement is measured on the poses received)
                reason = f"episode of {a.episode_s:g} s of policy time done"
                break
            if t_run0 is None and now - t_wall0 > a.startup_timeout:
                raise GraphCrashed(f"the policy did not start acting within {a.startup_timeout:g} s; "
                                   f"policy_node log:\n{log_tail(out / 'logs' / 'policy_node.log')}")
    except GraphCrashed as e:
        echo(f"[sim_graph] ERROR: {e}\n[sim_graph] stopping the graph")
        code = 1
    except KeyboardInterrupt:
        echo("[sim_graph] interrupted: stopping the graph")
        interrupted = True
        code = 130
    finally:
        codes = sup.stop(a.stop_timeout)
        monitor.stop()
    unclean = {n: c for n, c in codes.items() if c not in (0, None)}
    echo(f"[sim_graph] {reason or 'stopped'}; exit codes: " + ", ".join(f"{n}={c}" for n, c in codes.items()))
    if unclean and code == 0:
        echo(f"[sim_graph] ERROR: not every process stopped cleanly: {unclean}")
        code = 1
    summary = summarize(monitor, t_run0, C.TOPIC_OBJECT_POSE)
    summary.update(exit_codes=codes, reason=reason, object=a.object, tilt_deg=a.tilt, mode=a.mode, out=str(out))
    if summary.get("displacement_m") is not None:
        echo(f"[sim_graph] object displacement along the translation axis (world +y): "
             f"{summary['displacement_m'] * 1e3:+.1f} mm (max {summary['max_displacement_m'] * 1e3:+.1f} mm) "
             f"over {summary['policy_time_s']:.1f} s of policy time")
        pm = summary.get("policy_metrics")
        if pm:
            echo(f"[sim_graph] metrics from the policy's first action (paper): success {pm['success']}, "
                 f"max distance {pm['max_distance_m'] * 100:.2f} cm, average velocity {pm['avg_velocity_m_s'] * 100:.3f} cm/s"
                 f"{', dropped' if pm['dropped'] else ''}")
    else:
        echo("[sim_graph] no object displacement: the policy never acted")
    if a.record and not interrupted:
        summary["metrics"], summary["bag_errors"] = evaluate(out, a, echo)
        if summary["bag_errors"] and code == 0:
            code = 1
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    echo(f"[sim_graph] wrote {out / 'summary.json'}")
    return code


def summarize(monitor, t_run0: float | None, pose_topic: str) -> dict:
    poses = monitor.pose_array()
    if t_run0 is None or len(poses) == 0:
        return {"displacement_m": None}
    run = poses[poses[:, 0] >= t_run0]
    if len(run) == 0:
        return {"displacement_m": None}
    # Arrival order is not stamp order (best-effort delivery, a sim that re-sends its latest
    # samples while it waits in lockstep): everything below is in stamp order.
    run = run[np.argsort(run[:, 0], kind="stable")]
    dy = run[:, 2] - run[0, 2]  # world +y is the translation axis (constants: world frame)
    out = {"displacement_m": float(dy[-1]), "max_displacement_m": float(dy.max()),
           "policy_time_s": float(run[-1, 0] - run[0, 0]), "start_pos": run[0, 1:].tolist(), "end_pos": run[-1, 1:].tolist()}
    from tactile_iht.eval.metrics import translation_metrics   # the evaluation's one implementation
    out["policy_metrics"] = translation_metrics(run[:, 0], run[:, 1:4]).as_dict()
    return out


def recorder_closing_count(log_path: Path) -> int | None:
    """The message total of recorder_node's closing line ("bag closed: <path> (N messages: ...)"), or None."""
    import re
    try:
        m = re.findall(r"\[recorder_node\] bag closed: .* \((\d+) messages: ", log_path.read_text(errors="replace"))
    except OSError:
        return None
    return int(m[-1]) if m else None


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


def evaluate(out: Path, a: argparse.Namespace, echo=print) -> tuple[dict | None, list[str]]:
    """The bag's consistency check, metrics and plots (tactile_iht.eval). Returns (metrics,
    errors); a bag that does not hold what the recorder counted is an error, never a note."""
    bag = out / "bag"
    if not bag.exists():
        echo(f"[sim_graph] ERROR: no bag at {bag}: recorder_node wrote nothing")
        return None, [f"no bag at {bag}"]
    errors = check_bag(bag, out / "logs" / "recorder_node.log")
    if errors:
        echo(f"[sim_graph] ERROR: bag {bag} does not hold what recorder_node wrote: {'; '.join(errors)}")
    from tactile_iht.eval.bags import evaluate_bag
    from tactile_iht.io import BagError
    try:
        ev = evaluate_bag(bag, object_name=a.object, tilt_deg=a.tilt, plots_dir=out / "plots")
    except BagError as e:
        echo(f"[sim_graph] ERROR: bag {bag} cannot be evaluated: {e}")
        return None, errors + [str(e)]
    m = ev.rollout.metrics
    echo(f"[sim_graph] bag {bag} (from the recorder's start, ramp included); metrics (paper): success {m.success}, max distance {m.max_distance_m * 100:.2f} cm, "
         f"average velocity {m.avg_velocity_m_s * 100:.3f} cm/s; plots: {', '.join(str(p) for p in ev.plots)}")
    for p in ev.problems:
        # damage and count mismatches are in the ERROR line above; the rest are notes
        if not (p.startswith("partial:") or "metadata.yaml says" in p or "metadata.yaml is missing" in p):
            echo(f"[sim_graph] bag note: {p}")
    return m.as_dict(), errors


def main(argv: list[str] | None = None) -> int:
    from tactile_iht.signals import stop_on_sigint
    stop_on_sigint()
    a = build_parser().parse_args(argv)
    try:
        return run(a)
    except (ValueError, FileNotFoundError) as e:
        print(f"[sim_graph] error: {e}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
