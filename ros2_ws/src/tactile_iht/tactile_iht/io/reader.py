"""Read rosbag2 (MCAP) bags into per-topic numpy time series, without ROS.

    bag = read_bag("runs/rollout_01", require=["/object/pose"])
    pose = bag.pose()                   # PoseSeries: stamp, recv (N,), position (N, 3), ...
    js = bag.joints()                   # JointSeries of /allegro/joint_states, contract order
    tac = bag.cloud("/reskin/tactile")  # CloudSeries: data (N, 16, 6), field("sx", "sy", "sz")

``path`` is a bag directory (metadata.yaml + .mcap files; metadata.yaml may be missing when the
recorder was killed) or one ``.mcap`` file. A truncated or partly corrupt file yields every
message before the damage, with ``bag.partial`` set and the damage named in ``bag.problems``;
a file with nothing readable raises :class:`BagCorruptError`.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import yaml

from .. import constants as C
from . import types as T
from .cdr import deserialize
from .series import (DECODERS, CloudSeries, DiagnosticsSeries, JointSeries, PoseSeries, Series,
                     new_series)


class BagError(ValueError):
    """A bag cannot give what was asked for (the message says what and what was expected)."""


class BagCorruptError(BagError):
    """Not a readable MCAP / rosbag2 bag."""


class MissingTopicError(BagError, KeyError):
    """A needed topic is not in the bag."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class UnknownTypeError(BagError):
    """A needed topic has a type that cannot be decoded, or not the type the contract names."""


@dataclass
class TopicInfo:
    topic: str
    msgtype: str
    count: int = 0
    """Messages read (not the metadata's count)."""
    decoded: bool = False
    """Whether the topic was decoded into a series."""
    qos: Any = None
    """Offered QoS profiles from metadata.yaml (list of dicts) when present."""


@dataclass
class Bag:
    path: Path
    files: list[Path]
    topics: dict[str, TopicInfo]
    series: dict[str, Series]
    metadata: dict[str, Any] = field(default_factory=dict)
    """The ``rosbag2_bagfile_information`` mapping of metadata.yaml ({} when missing)."""
    problems: list[str] = field(default_factory=list)
    partial: bool = False
    """True when some file was truncated or corrupt (what came before the damage was read)."""

    @property
    def labels(self) -> dict[str, str]:
        """metadata.yaml custom_data (the recorder stores policy / object / tilt_deg there)."""
        return {str(k): str(v) for k, v in (self.metadata.get("custom_data") or {}).items()}

    def __contains__(self, topic: str) -> bool:
        return topic in self.series

    def __getitem__(self, topic: str) -> Series:
        if topic not in self.series:
            have = sorted(self.series)
            why = (f"it has type {self.topics[topic].msgtype}, which is not decoded"
                   if topic in self.topics else "it is not in the bag")
            raise MissingTopicError(f"bag {self.path}: no series for {topic} ({why}); decoded topics: {have}")
        return self.series[topic]

    def _typed(self, topic: str, cls: type) -> Any:
        s = self[topic]
        if not isinstance(s, cls):
            raise UnknownTypeError(f"bag {self.path}: {topic} has type {s.msgtype}, expected {cls.__name__}")
        return s

    def joints(self, topic: str = C.TOPIC_JOINT_STATES) -> JointSeries:
        return self._typed(topic, JointSeries)

    def cloud(self, topic: str = C.TOPIC_RESKIN_TACTILE) -> CloudSeries:
        return self._typed(topic, CloudSeries)

    def pose(self, topic: str = C.TOPIC_OBJECT_POSE) -> PoseSeries:
        return self._typed(topic, PoseSeries)

    def diagnostics(self, topic: str = C.TOPIC_DIAGNOSTICS) -> DiagnosticsSeries:
        return self._typed(topic, DiagnosticsSeries)


# ---------------------------------------------------------------------------------------------
def _load_metadata(path: Path) -> tuple[dict[str, Any], list[Path], list[str]]:
    problems: list[str] = []
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagCorruptError(f"{path} is neither a bag directory nor an .mcap file")
        return {}, [path], problems
    if not path.is_dir():
        raise BagError(f"bag {path} does not exist (expected a rosbag2 directory or an .mcap file)")
    meta_path = path / "metadata.yaml"
    meta: dict[str, Any] = {}
    if meta_path.exists():
        try:
            meta = (yaml.safe_load(meta_path.read_text()) or {}).get("rosbag2_bagfile_information") or {}
        except yaml.YAMLError as e:
            problems.append(f"{meta_path} is not valid YAML ({e}); reading the .mcap files directly")
            meta = {}
        if not isinstance(meta, dict):
            problems.append(f"{meta_path} has no rosbag2_bagfile_information mapping; ignored")
            meta = {}
    else:
        problems.append(f"{meta_path} is missing (recorder not closed?); reading the .mcap files directly")
    storage = meta.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise BagError(f"bag {path} uses storage {storage!r}; this reader reads 'mcap' bags only "
                       "(convert with `ros2 bag convert` or rosbags-convert)")
    rel = meta.get("relative_file_paths") or []
    files = [path / r for r in rel] if rel else sorted(path.glob("*.mcap"))
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        problems.append(f"files listed in metadata.yaml are missing: {missing}")
        files = [f for f in files if f.exists()]
    if not files:
        raise BagCorruptError(f"bag {path} contains no .mcap file")
    return meta, files, problems


def _records(file: Path, problems: list[str], progress=None) -> Iterator[tuple[str, Any]]:
    """Yield ('schema'|'channel'|'message', record) from one MCAP file, sequentially, stopping
    at the first damaged record (noted in problems as 'partial: ...')."""
    from mcap.exceptions import InvalidMagic
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    size = file.stat().st_size
    n = 0
    with open(file, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for rec in reader.records:
                if isinstance(rec, Message):
                    n += 1
                    if progress is not None and n % 2000 == 0:
                        progress.update(f.tell() - progress.n)
                    yield "message", rec
                elif isinstance(rec, Channel):
                    yield "channel", rec
                elif isinstance(rec, Schema):
                    yield "schema", rec
        except InvalidMagic as e:
            if n == 0 and f.tell() <= 16:
                raise BagCorruptError(f"{file} is not an MCAP file ({e}); expected MCAP magic bytes") from e
            problems.append(f"partial: {file} ends without a valid footer after {n} messages ({e})")
        except Exception as e:  # noqa: BLE001 - any decode error ends this file's readable part
            problems.append(f"partial: {file} is truncated or corrupt near byte {f.tell()} of {size} "
                            f"({type(e).__name__}: {e}); kept the {n} messages before it")
        if progress is not None:
            progress.update(max(0, size - progress.n))


def read_bag(path: str | os.PathLike, topics: Sequence[str] | None = None, require: Sequence[str] = (),
             joint_names: dict[str, Sequence[str]] | None = None, progress: bool = False) -> Bag:
    """Read a bag into per-topic series.

    topics: topics to decode (default: every topic of a supported type). require: topics that
    must be present and decodable, else MissingTopicError / UnknownTypeError (a contract topic
    must also have the contract's type). joint_names: per JointState topic, the names to read
    into columns (default: the contract's names for the hand, policy-action and extrinsics
    topics, else the first message's names). progress: show a tqdm bar per file.
    """
    path = Path(path)
    meta, files, problems = _load_metadata(path)
    wanted = None if topics is None else set(topics) | set(require)
    store = T.typestore()
    schemas: dict[int, Any] = {}
    chans: dict[int, tuple[str, str, bool]] = {}
    infos: dict[str, TopicInfo] = {}
    series: dict[str, Series] = {}
    qos_meta = {t["topic_metadata"]["name"]: t["topic_metadata"].get("offered_qos_profiles")
                for t in meta.get("topics_with_message_count") or [] if "topic_metadata" in t}
    for file in files:
        bar = None
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=file.stat().st_size, unit="B", unit_scale=True, desc=file.name, leave=False)
        try:
            for kind, rec in _records(file, problems, bar):
                if kind == "schema":
                    schemas[rec.id] = rec
                elif kind == "channel":
                    schema = schemas.get(rec.schema_id)
                    msgtype = T.normalize_type(schema.name) if schema is not None and schema.name else ""
                    info = infos.setdefault(rec.topic, TopicInfo(rec.topic, msgtype, qos=qos_meta.get(rec.topic)))
                    ok = (msgtype in DECODERS and msgtype in store.types and rec.message_encoding == "cdr"
                          and (wanted is None or rec.topic in wanted))
                    if ok and rec.topic not in series:
                        names = (joint_names or {}).get(rec.topic)
                        series[rec.topic] = new_series(rec.topic, msgtype, names)
                    info.decoded = ok
                    chans[rec.id] = (rec.topic, msgtype, ok)
                else:
                    topic, msgtype, ok = chans.get(rec.channel_id, ("", "", False))
                    if not topic:
                        problems.append(f"{file}: message on unknown channel {rec.channel_id} skipped")
                        continue
                    infos[topic].count += 1
                    if not ok:
                        continue
                    s = series[topic]
                    try:
                        msg = deserialize(bytes(rec.data), msgtype)
                    except Exception as e:  # noqa: BLE001 - a bad payload skips one message
                        s._skip(f"CDR decode failed ({type(e).__name__}: {e})")
                        continue
                    s.add(msg, rec.log_time)
        finally:
            if bar is not None:
                bar.close()
    for s in series.values():
        s.finish()
        problems.extend(s.problems)
    for name, info in infos.items():
        if not info.decoded and (wanted is None or name in wanted):
            why = ("not in the ROS 2 Jazzy type store" if info.msgtype not in store.types
                   else "no array decoder for it")
            problems.append(f"{name}: type {info.msgtype or '(no schema)'} not decoded ({why})")
    counts = {t["topic_metadata"]["name"]: t.get("message_count")
              for t in meta.get("topics_with_message_count") or [] if "topic_metadata" in t}
    for name, n in counts.items():
        got = infos[name].count if name in infos else 0
        if n is not None and got != n:
            problems.append(f"{name}: metadata.yaml says {n} messages, the files hold {got}")
    partial = any(p.startswith("partial:") for p in problems)
    if partial and not any(i.count for i in infos.values()):
        raise BagCorruptError(f"bag {path}: no readable message; " + "; ".join(problems))
    bag = Bag(path=path, files=files, topics=infos, series=series, metadata=meta, problems=problems,
              partial=partial)
    _check_required(bag, require)
    return bag


def _check_required(bag: Bag, require: Sequence[str]) -> None:
    missing = [t for t in require if t not in bag.topics]
    if missing:
        raise MissingTopicError(f"bag {bag.path} lacks topics {missing} (needed); it has {sorted(bag.topics)}")
    for t in require:
        info = bag.topics[t]
        expected = T.TOPIC_TYPES.get(t)
        if expected is not None and info.msgtype != expected:
            raise UnknownTypeError(f"bag {bag.path}: topic {t} has type {info.msgtype or '(none)'}, "
                                   f"expected {expected}")
        if t not in bag.series:
            raise UnknownTypeError(f"bag {bag.path}: topic {t} of type {info.msgtype or '(none)'} cannot be "
                                   f"decoded; decodable types: {sorted(DECODERS)}")


def iter_messages(path: str | os.PathLike, topics: Sequence[str] | None = None
                  ) -> Iterator[tuple[str, str, int, Any]]:
    """Every message of known type, in file order: (topic, msgtype, log_time_ns, decoded msg).
    The decoded messages are rosbags dataclasses with the ROS field names. Damage ends the
    iteration early (as in read_bag); unknown types are skipped."""
    path = Path(path)
    _, files, problems = _load_metadata(path)
    store = T.typestore()
    schemas: dict[int, Any] = {}
    chans: dict[int, tuple[str, str]] = {}
    for file in files:
        for kind, rec in _records(file, problems):
            if kind == "schema":
                schemas[rec.id] = rec
            elif kind == "channel":
                sc = schemas.get(rec.schema_id)
                chans[rec.id] = (rec.topic, T.normalize_type(sc.name) if sc is not None and sc.name else "")
            else:
                topic, msgtype = chans.get(rec.channel_id, ("", ""))
                if topic and msgtype in store.types and (topics is None or topic in topics):
                    yield topic, msgtype, rec.log_time, store.deserialize_cdr(bytes(rec.data), msgtype)


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def verify_file(file: Path) -> tuple[list[str], dict[str, int]]:
    """One .mcap file of :func:`verify_bag`: its disagreements ([] = finished and consistent) and
    its messages per topic by a stream read of every record (CRCs checked)."""
    from mcap.reader import make_reader
    out: list[str] = []
    chans: dict[int, str] = {}
    stream: dict[str, int] = {}
    damage: list[str] = []
    for kind, rec in _records(file, damage):
        if kind == "channel":
            chans[rec.id] = rec.topic
        elif kind == "message":
            topic = chans.get(rec.channel_id, f"(channel {rec.channel_id})")
            stream[topic] = stream.get(topic, 0) + 1
    out += [d.removeprefix("partial: ") for d in damage]
    name = file.name
    with open(file, "rb") as f:
        f.seek(max(0, file.stat().st_size - len(_MCAP_MAGIC)))
        finished = f.read() == _MCAP_MAGIC
    if not finished:
        out.append(f"{name} has no MCAP footer and summary (its writer was not finished)")
        return out, stream
    try:
        with open(file, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                out.append(f"{name} has no MCAP summary statistics (not finished)")
                return out, stream
            names = {cid: c.topic for cid, c in summary.channels.items()}
            stats = {names.get(cid, f"(channel {cid})"): n
                     for cid, n in summary.statistics.channel_message_counts.items() if n}
            if stats != stream:
                out.append(f"{name}: the MCAP summary counts {stats}, the file holds {stream}")
            if summary.statistics.message_count != sum(stream.values()):
                out.append(f"{name}: the MCAP summary counts {summary.statistics.message_count} messages, "
                           f"the file holds {sum(stream.values())}")
            indexed: dict[str, int] = {}
            for _, ch, _ in reader.iter_messages():
                indexed[ch.topic] = indexed.get(ch.topic, 0) + 1
            if indexed != stream:
                out.append(f"{name}: its indexes reach {indexed}, the file holds {stream}")
    except Exception as e:  # noqa: BLE001 - any failure of the summary / index read is a disagreement
        out.append(f"{name}: summary or indexed read failed ({type(e).__name__}: {e})")
    return out, stream


def verify_bag(path: str | os.PathLike) -> list[str]:
    """Check that a finished bag holds what it says it holds; returns one line per disagreement
    ([] = consistent). Compared, per topic and in total: metadata.yaml's message counts, each
    file's MCAP summary statistics, its indexed read (chunk and message indexes) and a stream read
    of every record (CRCs checked) to the footer. A missing metadata.yaml or summary, or a file
    that does not read to its end, is a disagreement too (the bag was not finished)."""
    path = Path(path)
    meta, files, problems = _load_metadata(path)
    out = [p for p in problems]
    held: dict[str, int] = {}          # stream read, all files
    for file in files:
        found, stream = verify_file(file)
        out += found
        for t, n in stream.items():
            held[t] = held.get(t, 0) + n
    if meta:
        counts = {t["topic_metadata"]["name"]: int(t.get("message_count") or 0)
                  for t in meta.get("topics_with_message_count") or [] if "topic_metadata" in t}
        for topic in sorted(set(counts) | set(held)):
            if counts.get(topic, 0) != held.get(topic, 0):
                out.append(f"{topic}: metadata.yaml says {counts.get(topic, 0)} messages, the files hold "
                           f"{held.get(topic, 0)}")
        total = meta.get("message_count")
        if total is not None and int(total) != sum(held.values()):
            out.append(f"metadata.yaml says {total} messages in total, the files hold {sum(held.values())}")
    return out
