"""ROS glue shared by the node modules: dataclass configs as ROS parameters, the contract's QoS
profiles, message conversion for the contract's topics, and the standard ``main`` wrapper.

It lives in its own ROS package (iht_ros) so that the core library, tactile_iht, never imports
rclpy: training, the mismatch tool and the tests of the core run without ROS.
"""
from __future__ import annotations

import dataclasses
import faulthandler
import gc
import os
import signal
import typing
from typing import Any, Callable, Sequence, TypeVar

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rcl_interfaces.msg import ParameterDescriptor
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import Header

from tactile_iht import constants as C

T = TypeVar("T")

# ---------------------------------------------------------------------------------------------
# QoS (DESIGN.md): sensor streams best effort, commands reliable depth 1.
SENSOR_QOS: QoSProfile = qos_profile_sensor_data
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
DEFAULT_QOS = QoSProfile(depth=10)
# sim_node's held joint targets (/sim/joint_target): reliable and deep, so a replay loses none
TARGET_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


# ---------------------------------------------------------------------------------------------
# Dataclass config <-> ROS parameters (dotted names for nesting, descriptions from docstrings).
def _field_docs(cls) -> dict[str, str]:
    """Attribute docstrings (the string literal right after a field) of a dataclass and of the
    dataclasses it inherits from (a subclass's own docstrings win)."""
    import ast
    import inspect
    import textwrap
    docs: dict[str, str] = {}
    for base in reversed(cls.__mro__[1:]):
        if dataclasses.is_dataclass(base):
            docs.update(_field_docs(base))
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return docs
    body = tree.body[0].body if tree.body else []
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr) \
                and isinstance(getattr(b, "value", None), ast.Constant) and isinstance(b.value.value, str):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def _to_param(value: Any) -> Any:
    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, list) and value and isinstance(value[0], int) and not isinstance(value[0], bool):
        if any(isinstance(v, float) for v in value):
            value = [float(v) for v in value]
    return value


def _kind(value: Any) -> str:
    """What a parameter value is, in the words of an error message."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        inner = {_kind(v) for v in value}
        if len(inner) == 1:
            return "a list of " + inner.pop().split(" ", 1)[1].split(" (")[0] + "s"
        return "a list" if not inner else "a mixed list"
    return type(value).__name__


def _coerce_override(node: Node, name: str, default: Any, doc: str) -> None:
    """Check the value given for `name` (YAML or command line) against the type of its default
    before rclpy sees it: an integer where a number is expected is converted (``-p timeout_s:=2``),
    anything else of the wrong type is one ValueError naming the parameter, the type it expects,
    its default and its description (which states the unit and range)."""
    from rclpy.parameter import Parameter
    overrides = getattr(node, "_parameter_overrides", {})
    given = overrides.get(name)
    if given is None:
        return
    value = given.value
    expected = _to_param(default)
    ok = False
    if isinstance(expected, bool):
        ok = isinstance(value, bool)
    elif isinstance(expected, float):
        if isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        else:
            ok = isinstance(value, float)
    elif isinstance(expected, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(expected, str):
        ok = isinstance(value, str)
    elif isinstance(expected, list):
        items = list(value) if isinstance(value, (list, tuple)) else None
        if items is not None and expected:
            want = expected[0]
            if isinstance(want, float) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
                value, ok = [float(v) for v in items], True
            else:
                ok = all(type(v) is type(want) for v in items)
        elif items is not None:
            ok = True
    if not ok:
        shown = repr(value) if isinstance(value, str) else str(value).lower() if isinstance(value, bool) else value
        raise ValueError(f"bad parameter for {node.get_name()}: {name!r} must be {_kind(expected)} "
                         f"(default {expected!r}{'; ' + doc if doc else ''}), got {shown} ({_kind(value)})")
    if value is not given.value:
        overrides[name] = Parameter(name, value=value)


def declare_config(node: Node, cls: type[T], prefix: str = "", *, reject_unknown: bool = True) -> T:
    """Declare one ROS parameter per dataclass field (nested dataclasses as dotted names), read
    them back (YAML / command line overrides applied) and return the config.

    Every error is one ValueError whose message names the parameter: a value of the wrong type
    (with the expected type, the default and the field's description), a value the dataclass's
    validator refuses (its message states the range), and, for the top-level call with
    ``reject_unknown``, a parameter given to the node that no field declares."""
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name = f"{prefix}{f.name}"
        ftype = hints.get(f.name)
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)  # type: ignore[misc]
        if dataclasses.is_dataclass(ftype) or dataclasses.is_dataclass(default):
            sub_cls = ftype if dataclasses.is_dataclass(ftype) else type(default)
            kwargs[f.name] = declare_config(node, sub_cls, prefix=f"{name}.", reject_unknown=False)
            continue
        doc = docs.get(f.name, "")
        desc = ParameterDescriptor(description=doc)
        if default is None:
            # Optional parameters: declared as strings, "" means None.
            _coerce_override(node, name, "", doc)
            value = node.declare_parameter(name, "", desc).value
            kwargs[f.name] = None if value in ("", None) else value
            continue
        _coerce_override(node, name, default, doc)
        value = node.declare_parameter(name, _to_param(default), desc).value
        if isinstance(default, tuple):
            value = tuple(value)
        elif isinstance(default, float) and isinstance(value, int):
            value = float(value)
        kwargs[f.name] = value
    if reject_unknown and not prefix:
        check_unknown_parameters(node)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"bad parameter for {node.get_name()} ({prefix or cls.__name__}): {e}") from e


def check_unknown_parameters(node: Node) -> None:
    """Raise ValueError naming every parameter given to `node` (YAML or command line) that it did
    not declare, with the closest declared names, so a typo cannot silently fall back to a
    default. declare_config calls it after declaring everything (qos_overrides.* are ignored)."""
    import difflib
    given = set(getattr(node, "_parameter_overrides", {}))
    declared = set(node._parameters)  # noqa: SLF001 (rclpy has no public "is declared" listing)
    unknown = sorted(n for n in given - declared if not n.startswith("qos_overrides."))
    if unknown:
        hints = []
        for n in unknown:
            close = [d for d in sorted(declared) if d.endswith("." + n)] or \
                difflib.get_close_matches(n, sorted(declared), n=2, cutoff=0.6)
            hints.append(f"{n!r}" + (f" (did you mean {' or '.join(map(repr, close))}?)" if close else ""))
        raise ValueError(f"unknown parameter{'s' if len(unknown) > 1 else ''} for {node.get_name()}: "
                         f"{', '.join(hints)}; its parameters: {', '.join(sorted(declared))}")


# ---------------------------------------------------------------------------------------------
# Messages.
def stamp_from_seconds(t: float):
    from builtin_interfaces.msg import Time
    sec = int(np.floor(t))
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)) % 1_000_000_000)


def seconds_from_stamp(stamp) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def joint_state_msg(stamp, position: np.ndarray, velocity: np.ndarray | None = None,
                    effort: np.ndarray | None = None, names: Sequence[str] = C.JOINT_NAMES) -> JointState:
    """JointState with the contract's names (CAN order). Arrays shape (16,)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = np.asarray(position, dtype=np.float64).tolist()
    if velocity is not None:
        msg.velocity = np.asarray(velocity, dtype=np.float64).tolist()
    if effort is not None:
        msg.effort = np.asarray(effort, dtype=np.float64).tolist()
    return msg


class JointOrderError(ValueError):
    pass


def joint_vector(msg: JointState, field: str = "position", names: Sequence[str] = C.JOINT_NAMES) -> np.ndarray:
    """Read a JointState field into the contract's order by name. Raises JointOrderError naming the
    problem (unknown or missing names, wrong lengths, non-finite values)."""
    values = list(getattr(msg, field))
    if len(msg.name) != len(values):
        raise JointOrderError(f"JointState has {len(msg.name)} names but {len(values)} {field} values")
    unknown = [n for n in msg.name if n not in names]
    if unknown:
        raise JointOrderError(f"unknown joint names {unknown}; expected {list(names)}")
    lookup = dict(zip(msg.name, values))
    missing = [n for n in names if n not in lookup]
    if missing:
        raise JointOrderError(f"JointState lacks joints {missing}")
    out = np.array([lookup[n] for n in names], dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise JointOrderError(f"non-finite {field} values {out.tolist()}")
    return out


_RAW_FIELDS = ("x", "y", "z", "bx", "by", "bz", "temperature")
_TACTILE_FIELDS = ("x", "y", "z", "sx", "sy", "sz")


def _cloud(header: Header, fields: Sequence[str], data: np.ndarray) -> PointCloud2:
    data = np.ascontiguousarray(data, dtype=np.float32)
    msg = PointCloud2()
    msg.header = header
    msg.height = 1
    msg.width = data.shape[0]
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1) for i, n in enumerate(fields)]
    msg.is_bigendian = False
    msg.point_step = 4 * len(fields)
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = True
    msg.data = data.tobytes()
    return msg


def raw_cloud(stamp, field_t: np.ndarray, temperature_c: np.ndarray) -> PointCloud2:
    """/reskin/raw: 16 points at the taxel positions (pad frame), fields x,y,z,bx,by,bz (tesla),
    temperature (deg C). field_t: (16, 3), temperature_c: (16,)."""
    data = np.column_stack([C.TAXEL_POS_PAD, np.asarray(field_t), np.asarray(temperature_c)])
    return _cloud(Header(stamp=stamp, frame_id=C.FRAME_PAD), _RAW_FIELDS, data)


def tactile_cloud(stamp, signs: np.ndarray) -> PointCloud2:
    """/reskin/tactile: fields x,y,z (taxel position) and sx, sy in {-1,0,1}, sz in {0,1}. signs: (16, 3)."""
    data = np.column_stack([C.TAXEL_POS_PAD, np.asarray(signs)])
    return _cloud(Header(stamp=stamp, frame_id=C.FRAME_PAD), _TACTILE_FIELDS, data)


def cloud_fields(msg: PointCloud2, names: Sequence[str]) -> np.ndarray:
    """Read named float32 fields of a PointCloud2 into (width, len(names)) float64. Raises
    ValueError naming missing fields or a wrong layout."""
    by_name = {f.name: f for f in msg.fields}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ValueError(f"PointCloud2 lacks fields {missing}; has {sorted(by_name)}")
    n = msg.width * msg.height
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if buf.size != n * msg.point_step:
        raise ValueError(f"PointCloud2 data is {buf.size} bytes, expected {n} x {msg.point_step}")
    rows = buf.reshape(n, msg.point_step)
    out = np.empty((n, len(names)))
    for k, name in enumerate(names):
        f = by_name[name]
        if f.datatype != PointField.FLOAT32:
            raise ValueError(f"PointCloud2 field {name} has datatype {f.datatype}, expected FLOAT32")
        out[:, k] = rows[:, f.offset:f.offset + 4].copy().view("<f4")[:, 0]
    return out


# ---------------------------------------------------------------------------------------------
def set_process_scheduling(realtime_priority: int = 0, nice: int = 0) -> str:
    """SCHED_FIFO at ``realtime_priority`` (> 0), or ``nice`` added to the niceness, for every thread
    of this process: Linux schedules threads, and DDS's receive threads exist before any node does
    (threads started later inherit the caller's). Returns "" or why not (no CAP_SYS_NICE / rtprio
    limit): the node warns and runs with normal scheduling."""
    try:
        for tid in map(int, os.listdir("/proc/self/task")):
            try:
                if realtime_priority > 0:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(realtime_priority)))
                elif nice:
                    os.setpriority(os.PRIO_PROCESS, tid, max(-20, min(19, os.getpriority(os.PRIO_PROCESS, tid) + int(nice))))
            except ProcessLookupError:    # a thread that just ended
                pass
    except OSError as e:
        what = f"realtime_priority={realtime_priority}" if realtime_priority > 0 else f"nice={nice}"
        return f"{what} not applied ({e}); running with normal scheduling"
    return ""


def run_node(factory: Callable[[], Node], args: list[str] | None = None, *, deferred_stop: bool = False) -> int:
    """Standard node main: init, build, spin, and always destroy and shut down. Returns an exit code.
    SIGUSR1 prints every thread's Python stack to stderr (the node's log): the supervisor sends it
    to a node that ignored SIGINT and SIGTERM, before it kills it, so the log says where it hung.

    deferred_stop: SIGINT and SIGTERM only *request* the stop. By default (rclpy's handlers) SIGINT
    raises KeyboardInterrupt at whatever bytecode the main thread is running, in the middle of a
    callback too, and both signals shut the context down from rclpy's signal thread while a
    callback may still be running. With deferred_stop the handlers only set a flag: the executor
    finishes the callback it is in, the spin loop ends, the node's ``close()`` runs with the
    context still up (it can still take waiting messages), then the node is destroyed and the
    context shut down. A second signal during close() is ignored (the supervisor's SIGKILL ends a
    close that hangs). For nodes whose callbacks must not be cut short: the recorder's bag writes.
    An exception from close() is one ``[error]`` line and exit code 1."""
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    if deferred_stop:
        return _run_node_deferred(factory, args)
    from rclpy.executors import SingleThreadedExecutor
    rclpy.init(args=args)
    node = None
    executor = None     # not rclpy.spin's global executor: that one outlives the node and holds it
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ValueError as e:  # configuration errors: one clear line, non-zero exit
        print(f"[error] {e}", flush=True)
        code = 2
    except Exception:
        # A SIGINT during a slow constructor shuts the context down under it, and rclpy then raises
        # whatever the interrupted call raises (e.g. a pybind RuntimeError): that is a clean stop.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            closer = getattr(node, "close", None)
            if callable(closer):
                closer()
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if rclpy.ok():
            rclpy.shutdown()
        node = executor = None
        _release_rmw()
    return code


def _release_rmw() -> None:
    """Finalise the rmw context (the DDS participant and its threads) now, before the process exits.
    rclpy finalises it when the last Python object that holds it is freed; a node is always in a
    reference cycle (its callbacks are its bound methods), so that happens in a garbage collection,
    and never for objects that ``gc.freeze()`` moved out of the collector's view (allegro_node and
    wire_world_node freeze after start-up so that a full collection cannot stall their real-time
    threads). The participant then outlived the interpreter and Fast DDS deleted it from a static
    destructor during ``exit()`` while rmw's graph listener thread still waited on its readers: a
    SIGSEGV (or a malloc abort) at the stop in some runs (core dump: ``node_listener ->
    __rmw_wait -> DataReaderHistory::get_first_untaken_info`` against ``~DomainParticipantFactory``
    in ``__run_exit_handlers``). Unfreezing and collecting here frees the node, so rcl finalises the
    context in this call, on this thread, with every rmw thread joined."""
    gc.unfreeze()
    gc.collect()


def _run_node_deferred(factory: Callable[[], Node], args: list[str] | None) -> int:
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    stop_requested: list[int] = []   # a list, not an Event: the handler must take no lock

    def request_stop(signum, _frame) -> None:
        stop_requested.append(signum)

    # Installed for the rest of the process: a late second signal must not raise during exit.
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    code = 0
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop_requested and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    except ValueError as e:  # configuration errors: one clear line, non-zero exit
        print(f"[error] {e}", flush=True)
        code = 2
    finally:
        if node is not None:
            closer = getattr(node, "close", None)
            if callable(closer):
                try:
                    closer()
                except Exception as e:  # noqa: BLE001 - one clear line, then destroy and shut down
                    print(f"[error] {node.get_name()}: {e}", flush=True)
                    code = code or 1
            if executor is not None:
                executor.remove_node(node)
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if rclpy.ok():
            rclpy.shutdown()
        node = executor = None
        _release_rmw()
    return code
