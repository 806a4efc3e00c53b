"""The Allegro driver core (:class:`~tactile_iht.hw.allegro_hand.AllegroHand`: CAN, the 300 Hz PD,
every watchdog) in a process of its own, behind :class:`HandProcess`, a stand-in for AllegroHand
with the same lifecycle, command and diagnostics calls.

Why a process: in one Python process every thread waits for the same GIL, so the node's executor
(DDS writes, logging, diagnostics) delays the PD thread however its threads are scheduled. With
real-time scheduling and three subscribers of /allegro/joint_states, p99 period error was 0.34 ms
in the node and 0.02 ms for the same core alone (docs/drivers.md); in wire-level graph episodes
0.84-1.39 ms against a 1 ms target.

Channels (multiprocessing, spawn start method: no fork of a process with DDS threads):
- states, core -> node: one fixed-size record per control tick (stamp + position, velocity,
  effort, target: 65 float64) written to a non-blocking pipe. A write of at most PIPE_BUF bytes is
  atomic, so records never interleave; a node that stops reading costs the core nothing (records
  are dropped and counted, ``dropped_states``), never a blocked PD tick.
- calls, node -> core: one request and its reply at a time on a duplex pipe, answered by the
  core's main thread. Each reply carries the log lines the core's threads queued since the last
  one (driver threads never write to the pipe themselves).

Each side outlives the other safely:
- The node gone (its end of the call pipe closed: it exited or was killed): the core closes the
  hand (zero torque -> System OFF -> period 0, AllegroHand.close) and exits.
- The core gone or not answering a call within ``call_timeout_s`` (it is killed then): the node
  sends the same stop sequence on a bus handle of its own (last resort: the core's handle died
  with it), reports the fault in diagnostics and in :meth:`HandProcess.health`; ``cleanup``
  starts a fresh core (then configure as after any fault).

The core ignores SIGINT: a Ctrl-C in the terminal reaches the node and the core together (one
process group), and the node stops the core in order (``close``). SIGTERM sent to the core alone
closes the hand and ends it.
"""
from __future__ import annotations

import atexit
import faulthandler
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from .allegro_hand import (AllegroConfig, AllegroHand, CommandError, ConfigureError, HandState, apply_realtime,
                           stop_frames)
from .can_transport import PythonCanTransport, TransmitError

STATE_VALUES = 1 + 4 * 16            # stamp, position, velocity, effort, target
STATE_BYTES = 8 * STATE_VALUES       # 520 bytes < PIPE_BUF (4096): one atomic pipe write
CALL_TIMEOUT_S = 2.0
"""A call the core does not answer within this (configure: configure_timeout_s more) is a hung
core: it is killed and the hand stopped from the node."""
START_TIMEOUT_S = 30.0               # a fresh interpreter importing numpy and python-can, on a loaded machine
_ERRORS = {"ConfigureError": ConfigureError, "CommandError": CommandError, "OSError": OSError, "ValueError": ValueError}


def transport_for(cfg: AllegroConfig) -> PythonCanTransport:
    """The CAN bus the configuration names (the udp_multicast port only for that interface)."""
    kw = {"port": cfg.can_udp_port} if cfg.can_interface == "udp_multicast" else {}
    return PythonCanTransport(cfg.can_interface, cfg.can_channel, cfg.can_bitrate, **kw)


# ------------------------------------------------------------------------------------- the core
def core_main(cfg: AllegroConfig, calls, states) -> None:
    """The core process: an AllegroHand whose states go to `states` and whose calls come on `calls`."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    faulthandler.enable()
    faulthandler.register(signal.SIGUSR1, all_threads=True)   # the supervisor's "where did it hang"
    sys.setswitchinterval(cfg.gil_switch_interval_s)
    # This thread answers the node one FIFO level below the driver threads (AllegroHand raises them
    # to realtime_priority): a normal-priority thread holding the GIL and preempted by other load
    # would stall them (priority inversion through the GIL).
    p = int(cfg.realtime_priority)
    rt_error = apply_realtime(p - 1 if p > 1 else p, cfg.cpu)
    logs: deque[tuple[str, str]] = deque(maxlen=200)
    if rt_error:
        logs.append(("warn", f"driver core: {rt_error}"))
    fd = states.fileno()
    os.set_blocking(fd, False)
    dropped = [0]

    def on_state(s: HandState) -> None:
        rec = np.empty(STATE_VALUES)
        rec[0] = s.stamp
        rec[1:17], rec[17:33], rec[33:49], rec[49:65] = s.position, s.velocity, s.effort, s.target
        try:
            os.write(fd, rec.tobytes())
        except BlockingIOError:
            dropped[0] += 1            # the node is not reading: its loss, never a late tick
        except BrokenPipeError:
            pass                       # the node is gone: the call pipe's end closes the hand

    hand = AllegroHand(cfg, lambda: transport_for(cfg), on_state=on_state,
                       log=lambda level, msg: logs.append((level, msg)))

    def stats() -> dict:
        return {**hand.stats(), "dropped_states": dropped[0], "core_pid": os.getpid()}

    def stop(signum, _frame) -> None:
        hand.close()
        os._exit(0)

    signal.signal(signal.SIGTERM, stop)
    table: dict[str, Callable] = {
        "configure": hand.configure, "activate": hand.activate, "deactivate": hand.deactivate,
        "cleanup": hand.cleanup, "close": hand.close, "set_command": hand.set_command,
        "stats": stats, "health": hand.health, "state": lambda: hand.state, "logs": lambda: None,
        "ping": os.getpid}
    while True:
        try:
            name, args = calls.recv()
        except (EOFError, OSError):
            print("[allegro_core] allegro_node gone (its call pipe closed): zero torque, System OFF", flush=True)
            hand.close()
            return
        try:
            reply = ("ok", table[name](*args))
        except Exception as e:  # noqa: BLE001 - every error goes back to the caller, by kind
            reply = ("err", type(e).__name__, str(e))
        pending = [logs.popleft() for _ in range(len(logs))]
        try:
            calls.send((*reply, pending))
        except (BrokenPipeError, OSError):
            hand.close()
            return
        if name == "close":
            return


# ------------------------------------------------------------------------------- the node's side
class CoreLost(RuntimeError):
    """The driver core process died or hung."""


class HandProcess:
    """AllegroHand's calls (configure, activate, deactivate, cleanup, close, set_command, stats,
    health, state) answered by a core process; states arrive on a thread of this process and go
    to `on_state`. Thread-safe: one call at a time."""

    def __init__(self, cfg: AllegroConfig, on_state: Callable[[HandState], None] | None = None,
                 log: Callable[[str, str], None] | None = None, call_timeout_s: float = CALL_TIMEOUT_S) -> None:
        self.cfg = cfg
        self._on_state = on_state or (lambda s: None)
        self._log = log or (lambda level, msg: None)
        self.call_timeout_s = call_timeout_s
        self.counters: dict[str, int] = {"rejected_commands": 0}   # the node's own, added to stats()
        self.lost = ""                 # why the core is gone ("" while it runs)
        self._lock = threading.RLock()
        self._closing = self._closed = False
        self._start()
        atexit.register(self.close)     # (before multiprocessing's own exit handler, which would terminate it)

    # --- the process ---------------------------------------------------------------------
    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        self._calls, child_calls = ctx.Pipe(duplex=True)
        self._states, child_states = ctx.Pipe(duplex=False)
        # daemon: an interpreter exit that skipped close() terminates it (SIGTERM: the core closes the hand)
        self.proc = ctx.Process(target=core_main, args=(self.cfg, child_calls, child_states), name="allegro_core",
                                daemon=True)
        self.proc.start()
        child_calls.close()
        child_states.close()
        self.lost = ""
        self._reader = threading.Thread(target=self._read_states, args=(self._states, self.proc),
                                        name="allegro_states", daemon=True)
        self._reader.start()
        self._call("ping", timeout_s=START_TIMEOUT_S)

    def _read_states(self, conn, proc) -> None:
        fd, buf = conn.fileno(), b""
        while True:
            try:
                chunk = os.read(fd, 64 * STATE_BYTES)
            except OSError:
                return
            if not chunk:
                if not self._closing:
                    self._lose(f"driver core process (pid {proc.pid}) exited", proc)
                return
            buf += chunk
            n = len(buf) // STATE_BYTES
            for i in range(n):
                rec = np.frombuffer(buf, np.float64, STATE_VALUES, i * STATE_BYTES)
                self._on_state(HandState(float(rec[0]), rec[1:17].copy(), rec[17:33].copy(),
                                         rec[33:49].copy(), rec[49:65].copy()))
            buf = buf[n * STATE_BYTES:]

    def _lose(self, why: str, proc=None) -> None:
        """The core died or hung: kill what is left of it, and stop the hand from here. `proc`: the
        core the caller saw die (a reader thread outlives its core; a fresh one is not its concern)."""
        with self._lock:
            if self.lost or (proc is not None and proc is not self.proc):
                return
            if self.proc.is_alive():
                self.proc.kill()
            self.proc.join(timeout=2.0)
            code = self.proc.exitcode
            self.lost = f"{why} (exit code {code})"
            try:
                bus = transport_for(self.cfg)
            except OSError as e:
                sent = f"cannot send the stop sequence: {e}"
            else:
                try:
                    failed = 0
                    for fr in stop_frames(self.cfg.device_id):
                        try:
                            bus.send(fr)
                        except TransmitError:
                            failed += 1
                    sent = "zero torque, System OFF, period 0 sent from allegro_node" + (
                        f" ({failed} frames failed)" if failed else "")
                finally:
                    bus.shutdown()
            self.lost += f"; {sent}"
        self._log("error", f"FAULT: {self.lost}")

    def _call(self, name: str, *args, timeout_s: float | None = None):
        with self._lock:
            if self.lost:
                raise CoreLost(self.lost)
            try:
                self._calls.send((name, args))
                answered = self._calls.poll(self.call_timeout_s if timeout_s is None else timeout_s)
                reply = self._calls.recv() if answered else None
            except (EOFError, OSError):
                reply = None
                answered = True
            if reply is None:
                why = (f"driver core process (pid {self.proc.pid}) did not answer {name} within "
                       f"{self.call_timeout_s if timeout_s is None else timeout_s:g} s; killed") if not answered else \
                    f"driver core process (pid {self.proc.pid}) exited"
                self._lose(why)
                raise CoreLost(self.lost)
        for level, msg in reply[-1]:
            self._log(level, msg)
        if reply[0] == "ok":
            return reply[1]
        raise _ERRORS.get(reply[1], RuntimeError)(reply[2])

    # --- AllegroHand's calls ---------------------------------------------------------------
    def _restart(self) -> None:
        """A fresh core after a lost one (unconfigured: it sends nothing but the configure sequence)."""
        self._states.close()
        self._start()

    def configure(self) -> None:
        """AllegroHand.configure; a lost core is replaced first (configure comes only from the
        unconfigured state, where a fresh core is what the lifecycle expects)."""
        try:
            with self._lock:
                if not self.lost and not self.proc.is_alive():
                    self._lose(f"driver core process (pid {self.proc.pid}) exited")
                if self.lost:
                    self._restart()
            self._call("configure", timeout_s=self.cfg.configure_timeout_s + 2.0 * self.call_timeout_s)
        except CoreLost as e:
            raise ConfigureError(str(e)) from None

    def activate(self) -> None:
        try:
            self._call("activate")
        except CoreLost as e:
            raise ConfigureError(str(e)) from None

    def deactivate(self) -> None:
        self._quiet("deactivate")

    def cleanup(self) -> None:
        """AllegroHand.cleanup; after a lost core, a fresh one (unconfigured)."""
        with self._lock:
            if self.lost:
                self._restart()
                return
        self._quiet("cleanup")

    def close(self) -> None:
        """Zero torque -> System OFF -> period 0 (by the core, or from here if it is gone); the core
        process ends. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closing = True
            self._quiet("close")
            self.proc.join(timeout=5.0)
            if self.proc.is_alive():
                self._lose(f"driver core process (pid {self.proc.pid}) did not exit after close")
            self._closed = True
            self._calls.close()

    def set_command(self, q_target: np.ndarray) -> None:
        q = np.asarray(q_target, dtype=np.float64)
        try:
            self._call("set_command", q)
        except CoreLost:
            pass   # the fault is reported by health(); there is no hand to command

    def stats(self) -> dict:
        try:
            s = self._call("stats")
        except CoreLost:
            s = {"state": AllegroHand.FAULT, "fault": self.lost}
        s["rejected_commands"] = s.get("rejected_commands", 0) + self.counters["rejected_commands"]
        return s

    def health(self) -> tuple[str, str]:
        try:
            return tuple(self._call("health"))
        except CoreLost:
            return "error", f"fault: {self.lost}"

    @property
    def state(self) -> str:
        if self._closed:
            return AllegroHand.CLOSED
        try:
            return self._call("state")
        except CoreLost:
            return AllegroHand.FAULT

    def poll_logs(self) -> None:
        """Bring the core's queued log lines over now (they also come with every reply)."""
        self._quiet("logs")

    def _quiet(self, name: str, *args) -> None:
        try:
            self._call(name, *args)
        except CoreLost:
            pass
