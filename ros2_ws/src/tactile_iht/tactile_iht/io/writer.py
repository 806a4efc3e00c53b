"""A rosbag2 directory writer (MCAP storage, metadata.yaml version 9 as ROS 2 Jazzy writes it)
for messages that are already CDR-serialized (``rclpy.serialization.serialize_message`` or
rosbags), so recording needs no deserialization and no ROS import here.

Crash safety: messages go into MCAP chunks; a chunk is written to the file when it reaches
``chunk_size`` bytes or ``flush_interval_s`` after its first message, whichever comes first. A
writer that is killed leaves an MCAP without summary whose complete chunks every reader of this
package still reads; ``python -m tactile_iht.io reindex BAG`` (:mod:`tactile_iht.io.reindex`)
turns it into a finished bag that rosbags and the mcap indexed reader open.
:meth:`BagWriter.close` writes the summary, the footer and metadata.yaml. ``custom_data`` is also
written at the start, as the MCAP metadata record :data:`CUSTOM_DATA_RECORD`, so that the
labels of a killed recording survive in its .mcap.

Interrupted writes: the mcap writer is plain Python, so an exception raised in the middle of one
of its calls (a KeyboardInterrupt from SIGINT lands at any bytecode of the main thread) leaves
its state half-updated: a chunk counted in the statistics but never written, a record whose
length field was never filled in, file offsets that no longer match the file. Finishing such a
writer would write a summary and a metadata.yaml that count messages the file does not hold.
So a write, flush or close that does not complete marks the writer *broken*: every later call
raises :class:`BagWriteError`, and :meth:`BagWriter.close` closes the file without summary and
without metadata.yaml (a bag like a killed recorder's, readable up to its last complete chunk)
and raises :class:`BagWriteError` naming the interruption. Programs that stop on a signal must
therefore never let the signal interrupt a write: the recorder handles SIGINT / SIGTERM as a
stop request (``iht_ros.rosutil.run_node(..., deferred_stop=True)``).

Layout::

    <path>/metadata.yaml
    <path>/<name>_0.mcap
"""
from __future__ import annotations

import contextlib
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .types import message_definition, normalize_type, type_hash

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
CUSTOM_DATA_RECORD = "tactile_iht.custom_data"
"""Name of the MCAP metadata record that holds metadata.yaml's custom_data (written at the start)."""


def qos_dict(reliability: str = "reliable", durability: str = "volatile", history: str = "keep_last",
             depth: int = 10, liveliness: str = "automatic") -> dict[str, Any]:
    """One offered QoS profile in the metadata.yaml v9 form (policy names as lower-case strings,
    durations as {sec, nsec}; 'infinite' durations as the rmw default 0x7FFFFFFF s)."""
    inf = {"sec": 2147483647, "nsec": 4294967295}
    return {"history": history, "depth": int(depth), "reliability": reliability, "durability": durability,
            "deadline": dict(inf), "lifespan": dict(inf), "liveliness": liveliness,
            "liveliness_lease_duration": dict(inf), "avoid_ros_namespace_conventions": False}


class _DirectFile:
    """Write-through file for the MCAP writer: every write() reaches the OS before it returns
    (mcap wraps raw files in a BufferedWriter it never flushes, so plain open() is not enough)."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


class BagWriteError(RuntimeError):
    """A write, flush or close of a :class:`BagWriter` did not complete; the bag is not finished."""


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel_id: int
    qos: list[dict[str, Any]]
    rihs01: str
    count: int = 0


class BagWriter:
    """Write serialized messages to a new rosbag2 directory.

    ``path`` must not exist yet (as with ``ros2 bag record -o``). Use as a context manager or
    call :meth:`close`; closing twice is harmless. Thread-safe: one lock around every write,
    flush and the close (no write after close). A call interrupted half-way by an exception
    breaks the writer (see the module docstring): later calls and the close raise BagWriteError.

    chunk_size: bytes of uncompressed messages per MCAP chunk. flush_interval_s: a chunk older
    than this is written even if not full (bounds what a killed writer loses). compression:
    "zstd", "lz4" or "none" (per chunk, inside the MCAP; metadata compression stays empty).
    custom_data: string map stored in metadata.yaml (e.g. policy, object, tilt_deg labels).
    """

    def __init__(self, path: str | os.PathLike, *, chunk_size: int = 1 << 20, flush_interval_s: float = 1.0,
                 compression: str = "zstd", custom_data: Mapping[str, Any] | None = None) -> None:
        from mcap.writer import CompressionType, Writer
        if chunk_size < 1024:
            raise ValueError(f"chunk_size must be >= 1024 bytes, got {chunk_size}")
        if flush_interval_s <= 0:
            raise ValueError(f"flush_interval_s must be > 0 s, got {flush_interval_s}")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression must be one of {sorted(kinds)}, got {compression!r}")
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag directory {self.path} already exists; choose a new output path")
        self.path.mkdir(parents=True)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.file_name = f"{self.path.name}_0.mcap"
        # Unbuffered: a finished chunk reaches the OS at once, so a SIGKILL loses at most the open chunk.
        self._file = _DirectFile(self.path / self.file_name)
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._mcap.start(profile="ros2", library="tactile_iht.io.BagWriter")
        if self.custom_data:
            self._mcap.add_metadata(CUSTOM_DATA_RECORD, dict(self.custom_data))
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._lock = threading.Lock()
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._chunk_opened_ns: int | None = None
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self.closed = False
        self.broken: str | None = None
        """Why the writer is broken (an interrupted write, flush or close), else None."""

    # ------------------------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, qos_profiles: Sequence[Mapping[str, Any]] = (),
                  msgdef: str | None = None) -> None:
        """Register a topic before writing to it. msgtype: 'pkg/msg/Name'. qos_profiles: the
        publishers' offered QoS (see :func:`qos_dict`). msgdef: ros2msg definition text; looked
        up in the Jazzy type store when None."""
        msgtype = normalize_type(msgtype)
        with self._lock:
            self._check_open()
            if topic in self._topics:
                if self._topics[topic].msgtype != msgtype:
                    raise ValueError(f"topic {topic} already added with type {self._topics[topic].msgtype}, "
                                     f"not {msgtype}")
                return
            text = None if msgtype in self._schemas else (msgdef if msgdef is not None else message_definition(msgtype))
            qos = [dict(q) for q in qos_profiles]
            rihs = type_hash(msgtype)
            meta = {"offered_qos_profiles": yaml.safe_dump(qos, sort_keys=False) if qos else "",
                    "topic_type_hash": rihs}
            with self._guard("add_topic"):
                if text is not None:
                    self._schemas[msgtype] = self._mcap.register_schema(name=msgtype, encoding="ros2msg",
                                                                        data=text.encode())
                chan = self._mcap.register_channel(topic=topic, message_encoding="cdr",
                                                   schema_id=self._schemas[msgtype], metadata=meta)
                self._topics[topic] = _Topic(topic, msgtype, chan, qos, rihs)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message. log_time_ns: receive time, ns since the epoch
        (the bag's time axis); publish_time_ns defaults to log_time_ns."""
        with self._lock:
            self._check_open()
            t = self._topics.get(topic)
            if t is None:
                raise KeyError(f"topic {topic} was not added to the bag; call add_topic first")
            log_time_ns = int(log_time_ns)
            publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
            data = bytes(data)
            with self._guard("write"):
                self._mcap.add_message(channel_id=t.channel_id, log_time=log_time_ns, data=data,
                                       publish_time=publish_time_ns, sequence=t.count)
                t.count += 1
                self._first_ns = log_time_ns if self._first_ns is None else min(self._first_ns, log_time_ns)
                self._last_ns = log_time_ns if self._last_ns is None else max(self._last_ns, log_time_ns)
                now = time.monotonic_ns()
                if self._chunk_opened_ns is None:
                    self._chunk_opened_ns = now
                elif now - self._chunk_opened_ns >= self._flush_interval_ns:
                    self._flush_locked()

    def flush(self) -> None:
        """Write the open chunk now."""
        with self._lock:
            if not self.closed:
                self._check_open()
                with self._guard("flush"):
                    self._flush_locked()

    def flush_if_due(self) -> None:
        """Write the open chunk if it is older than flush_interval_s (a recorder timer calls this
        so that a quiet topic's last messages reach the file too)."""
        with self._lock:
            if not self.closed and self.broken is None and self._chunk_opened_ns is not None \
                    and time.monotonic_ns() - self._chunk_opened_ns >= self._flush_interval_ns:
                with self._guard("flush"):
                    self._flush_locked()

    def _flush_locked(self) -> None:
        self._mcap.flush()
        self._chunk_opened_ns = None

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {name: t.count for name, t in self._topics.items()}

    def close(self) -> Path:
        """Finish the MCAP (summary, footer) and write metadata.yaml. Returns the bag directory.
        A broken writer (an interrupted call, see the module docstring) gets neither: its file is
        closed as it is and BagWriteError is raised (every time close is called)."""
        with self._lock:
            if self.closed:
                if self.broken is not None:
                    raise BagWriteError(self._broken_text())
                return self.path
            self.closed = True
            if self.broken is None:
                try:
                    with self._guard("close"):
                        self._mcap.finish()
                finally:
                    self._file.close()
            else:
                self._file.close()
            if self.broken is not None:
                raise BagWriteError(self._broken_text())
            write_metadata(self.path, self._metadata())
            return self.path

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_open(self) -> None:
        if self.broken is not None:
            raise BagWriteError(self._broken_text())
        if self.closed:
            raise RuntimeError(f"bag {self.path} is closed")

    @contextlib.contextmanager
    def _guard(self, what: str):
        """Around every change of the mcap writer's state (the lock held): an exception that
        leaves it half-way marks the writer broken."""
        try:
            yield
        except BaseException as e:
            if self.broken is None:
                self.broken = f"{what} interrupted by {type(e).__name__}" + (f" ({e})" if str(e) else "")
            raise

    def _broken_text(self) -> str:
        return (f"bag {self.path} is not finished: a {self.broken}; the MCAP is left without summary "
                f"(readable up to its last complete chunk) and there is no metadata.yaml")

    def _metadata(self) -> dict[str, Any]:
        return bag_metadata([self.file_name],
                            [(t.name, t.msgtype, t.qos, t.rihs01, t.count) for t in self._topics.values()],
                            self._first_ns, self._last_ns, self.custom_data)


def bag_metadata(files: Sequence[str], topics: Sequence[tuple[str, str, list, str, int]],
                 first_ns: int | None, last_ns: int | None, custom_data: Mapping[str, str],
                 file_counts: Sequence[tuple[int | None, int | None, int]] | None = None) -> dict[str, Any]:
    """metadata.yaml (version 9) as a mapping. topics: (name, type, offered QoS list, RIHS01 hash,
    message count) each; first_ns / last_ns: the earliest and latest log time (None: no message);
    file_counts: per file (first_ns, last_ns, messages), default: one file holding everything."""
    start = first_ns or 0
    duration = (last_ns - first_ns) if first_ns is not None and last_ns is not None else 0
    total = sum(int(t[4]) for t in topics)
    if file_counts is None:
        file_counts = [(first_ns, last_ns, total)]
    entries = [{"topic_metadata": {"name": name, "type": msgtype, "serialization_format": "cdr",
                                   "offered_qos_profiles": list(qos), "type_description_hash": rihs},
                "message_count": int(count)} for name, msgtype, qos, rihs, count in topics]
    file_entries = [{"path": f, "starting_time": {"nanoseconds_since_epoch": int(a or 0)},
                     "duration": {"nanoseconds": int(b - a) if a is not None and b is not None else 0},
                     "message_count": int(n)} for f, (a, b, n) in zip(files, file_counts)]
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(total),
        "topics_with_message_count": entries,
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": list(files),
        "files": file_entries,
        "custom_data": {str(k): str(v) for k, v in custom_data.items()},
        "ros_distro": ROS_DISTRO,
    }}


def write_metadata(path: Path, metadata: Mapping[str, Any]) -> None:
    """Write <path>/metadata.yaml atomically (a temporary file renamed over it)."""
    meta = Path(path) / "metadata.yaml"
    tmp = Path(path) / ".metadata.yaml.tmp"
    tmp.write_text(yaml.safe_dump(dict(metadata), sort_keys=False))
    os.replace(tmp, meta)
