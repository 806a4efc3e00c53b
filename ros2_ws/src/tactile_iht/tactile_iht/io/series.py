"""Per-topic time series decoded from a bag into numpy arrays, one class per contract type.

Every series has ``stamp_ns`` (header stamp; for /clock the clock value) and ``recv_ns`` (the
bag's log time, when the recorder received it), both (N,) int64 ns, sorted by receive time, and
``stamp`` / ``recv`` in float64 seconds. Decoders collect messages one at a time
(:meth:`add`) and build the arrays in :meth:`finish`; a message they cannot use is skipped and
named in ``problems``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..transforms import xyzw_to_wxyz
from . import types as T

_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass
class Series:
    """Common part: topic, message type, times, and what was skipped."""

    topic: str
    msgtype: str
    stamp_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    recv_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    problems: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.recv_ns.shape[0])

    @property
    def stamp(self) -> np.ndarray:
        """Header stamps, (N,) float64 s."""
        return self.stamp_ns.astype(np.float64) * 1e-9

    @property
    def recv(self) -> np.ndarray:
        """Receive (log) times, (N,) float64 s."""
        return self.recv_ns.astype(np.float64) * 1e-9

    # decoder protocol -------------------------------------------------------------------------
    def _begin(self) -> None:
        self._st: list[int] = []
        self._rv: list[int] = []
        self._skipped = 0

    def _skip(self, why: str) -> None:
        self._skipped += 1
        if self._skipped <= 3:
            self.problems.append(f"{self.topic}: skipped a message: {why}")

    def _finish_times(self) -> np.ndarray:
        """Set the time arrays; returns the sort order (by receive time) for the data arrays."""
        rv = np.asarray(self._rv, dtype=np.int64)
        order = np.argsort(rv, kind="stable")
        self.recv_ns = rv[order]
        self.stamp_ns = np.asarray(self._st, dtype=np.int64)[order]
        if self._skipped > 3:
            self.problems.append(f"{self.topic}: {self._skipped} messages skipped in all")
        return order


@dataclass
class JointSeries(Series):
    """sensor_msgs/JointState read by name. position/velocity/effort: (N, len(names)) float64
    (rad, rad/s, N*m for the hand); NaN where a message lacks the joint or the field."""

    names: tuple[str, ...] = ()
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    effort: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def _begin(self) -> None:
        super()._begin()
        self._rows: dict[str, list[np.ndarray]] = {"position": [], "velocity": [], "effort": []}
        self._col: dict[tuple[str, ...], np.ndarray] = {}
        self._unknown: set[str] = set()

    def add(self, msg, recv_ns: int) -> None:
        names = tuple(msg.name)
        if not self.names:
            self.names = names
        cols = self._col.get(names)
        if cols is None:
            want = {n: k for k, n in enumerate(self.names)}
            cols = np.array([want.get(n, -1) for n in names], dtype=np.int64)
            self._col[names] = cols
            self._unknown.update(n for n in names if n not in want)
        identity = names == self.names
        rows = {}
        for f in ("position", "velocity", "effort"):
            v = np.asarray(getattr(msg, f), dtype=np.float64)
            if v.size and v.size != len(names):
                self._skip(f"{len(names)} names but {v.size} {f} values")
                return
            if identity or not v.size:
                rows[f] = v if v.size else None  # None: the field is absent (NaN row at finish)
            else:
                row = np.full(len(self.names), np.nan)
                ok = cols >= 0
                row[cols[ok]] = v[ok]
                rows[f] = row
        for f, row in rows.items():
            self._rows[f].append(row)
        self._st.append(_stamp_ns(msg.header))
        self._rv.append(recv_ns)

    def finish(self) -> None:
        order = self._finish_times()
        n = len(self.names)
        nan = np.full(n, np.nan)
        for f, rows in self._rows.items():
            arr = np.vstack([nan if r is None else r for r in rows]) if rows else np.zeros((0, n))
            setattr(self, f, arr[order])
        if self._unknown:
            self.problems.append(f"{self.topic}: names {sorted(self._unknown)} ignored; reading {list(self.names)}")

    def column(self, name: str, field_name: str = "position") -> np.ndarray:
        """One joint's values, (N,)."""
        if name not in self.names:
            raise KeyError(f"{self.topic} has no joint {name!r}; names are {list(self.names)}")
        return getattr(self, field_name)[:, self.names.index(name)]


@dataclass
class CloudSeries(Series):
    """sensor_msgs/PointCloud2 with a fixed number of points. data: (N, P, F) float64 in the
    order of ``fields`` (for /reskin/raw: x,y,z m, bx,by,bz T, temperature degC)."""

    fields: tuple[str, ...] = ()
    frame_id: str = ""
    data: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))

    def _begin(self) -> None:
        super()._begin()
        self._frames: list[np.ndarray] = []
        self._layout: tuple | None = None
        self._dtype: np.dtype | None = None
        self._points = -1

    def add(self, msg, recv_ns: int) -> None:
        layout = (tuple((f.name, f.offset, f.datatype, f.count) for f in msg.fields), msg.point_step,
                  bool(msg.is_bigendian))
        if self._layout is None:
            bad = [f.name for f in msg.fields if f.datatype not in _PF_DTYPES or f.count != 1]
            if bad:
                self._skip(f"fields {bad} have an unsupported datatype or count")
                return
            self._layout = layout
            order = ">" if msg.is_bigendian else "<"
            self.fields = tuple(f.name for f in msg.fields)
            self._dtype = np.dtype({"names": list(self.fields),
                                    "formats": [order + _PF_DTYPES[f.datatype] for f in msg.fields],
                                    "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
            self._points = int(msg.width) * int(msg.height)
            self.frame_id = msg.header.frame_id
        elif layout != self._layout:
            self._skip(f"field layout changed to {[f[0] for f in layout[0]]}")
            return
        n = int(msg.width) * int(msg.height)
        raw = np.asarray(msg.data, dtype=np.uint8).tobytes()
        if n != self._points or len(raw) != n * msg.point_step:
            self._skip(f"{n} points / {len(raw)} bytes, expected {self._points} points of {msg.point_step} bytes")
            return
        rec = np.frombuffer(raw, dtype=self._dtype, count=n)
        self._frames.append(np.stack([rec[f].astype(np.float64) for f in self.fields], axis=-1))
        self._st.append(_stamp_ns(msg.header))
        self._rv.append(recv_ns)

    def finish(self) -> None:
        order = self._finish_times()
        p = max(self._points, 0)
        self.data = (np.stack(self._frames) if self._frames else np.zeros((0, p, len(self.fields))))[order]

    def field(self, *names: str) -> np.ndarray:
        """Selected fields, (N, P, len(names)); one name gives (N, P)."""
        missing = [n for n in names if n not in self.fields]
        if missing:
            raise KeyError(f"{self.topic} has no fields {missing}; fields are {list(self.fields)}")
        idx = [self.fields.index(n) for n in names]
        out = self.data[..., idx]
        return out[..., 0] if len(names) == 1 else out


@dataclass
class PoseSeries(Series):
    """geometry_msgs/PoseStamped. position: (N, 3) m; orientation_xyzw: (N, 4) (ROS order);
    ``quat_wxyz`` gives the MuJoCo order. frame_id: of the first message."""

    frame_id: str = ""
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    orientation_xyzw: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def _begin(self) -> None:
        super()._begin()
        self._p: list[tuple] = []
        self._q: list[tuple] = []

    def add(self, msg, recv_ns: int) -> None:
        if not self.frame_id:
            self.frame_id = msg.header.frame_id
        elif msg.header.frame_id != self.frame_id:
            self._skip(f"frame_id {msg.header.frame_id!r} differs from {self.frame_id!r}")
            return
        p, q = msg.pose.position, msg.pose.orientation
        self._p.append((p.x, p.y, p.z))
        self._q.append((q.x, q.y, q.z, q.w))
        self._st.append(_stamp_ns(msg.header))
        self._rv.append(recv_ns)

    def finish(self) -> None:
        order = self._finish_times()
        self.position = np.asarray(self._p, dtype=np.float64).reshape(-1, 3)[order]
        self.orientation_xyzw = np.asarray(self._q, dtype=np.float64).reshape(-1, 4)[order]

    @property
    def quat_wxyz(self) -> np.ndarray:
        return xyzw_to_wxyz(self.orientation_xyzw)


@dataclass
class DiagStatus:
    name: str
    level: int
    message: str
    hardware_id: str
    values: dict[str, str]


@dataclass
class DiagnosticsSeries(Series):
    """diagnostic_msgs/DiagnosticArray. statuses[k]: the list of statuses of message k."""

    statuses: list[list[DiagStatus]] = field(default_factory=list)

    def _begin(self) -> None:
        super()._begin()
        self._s: list[list[DiagStatus]] = []

    def add(self, msg, recv_ns: int) -> None:
        self._s.append([DiagStatus(s.name, int(s.level), s.message, s.hardware_id,
                                   {kv.key: kv.value for kv in s.values}) for s in msg.status])
        self._st.append(_stamp_ns(msg.header))
        self._rv.append(recv_ns)

    def finish(self) -> None:
        order = self._finish_times()
        self.statuses = [self._s[i] for i in order]

    def names(self) -> list[str]:
        """Every status name seen, in first-seen order."""
        seen: dict[str, None] = {}
        for row in self.statuses:
            for s in row:
                seen.setdefault(s.name, None)
        return list(seen)

    def level(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(recv times (M,) s, levels (M,) int) of one status name (0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
        t, v = [], []
        for tr, row in zip(self.recv, self.statuses):
            for s in row:
                if s.name == name:
                    t.append(tr)
                    v.append(s.level)
        return np.asarray(t), np.asarray(v, dtype=np.int64)

    def value(self, name: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """(recv times (M,) s, float values (M,)) of one key of one status; NaN if not a number."""
        t, v = [], []
        for tr, row in zip(self.recv, self.statuses):
            for s in row:
                if s.name == name and key in s.values:
                    t.append(tr)
                    try:
                        v.append(float(s.values[key]))
                    except ValueError:
                        v.append(np.nan)
        return np.asarray(t), np.asarray(v)


@dataclass
class ClockSeries(Series):
    """rosgraph_msgs/Clock: stamp_ns is the clock value."""

    def add(self, msg, recv_ns: int) -> None:
        self._st.append(int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec))
        self._rv.append(recv_ns)

    def finish(self) -> None:
        self._finish_times()


DECODERS: dict[str, type[Series]] = {
    T.JOINT_STATE: JointSeries,
    T.POINT_CLOUD2: CloudSeries,
    T.POSE_STAMPED: PoseSeries,
    T.DIAGNOSTIC_ARRAY: DiagnosticsSeries,
    T.CLOCK: ClockSeries,
}


def new_series(topic: str, msgtype: str, names: Sequence[str] | None = None) -> Series:
    """An empty decoder for a topic of a supported type (KeyError otherwise)."""
    cls = DECODERS[msgtype]
    kwargs: dict[str, Any] = {}
    if cls is JointSeries:
        kwargs["names"] = tuple(names) if names else T.JOINT_NAMES_OF_TOPIC.get(topic, ())
    s = cls(topic=topic, msgtype=msgtype, **kwargs)
    s._begin()
    return s
