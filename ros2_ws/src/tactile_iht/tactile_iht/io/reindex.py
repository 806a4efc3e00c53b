"""Repair a bag its recorder did not finish (SIGKILL, power loss), like ``ros2 bag reindex``:
rebuild each .mcap that lacks a valid summary and footer from the records it holds, and write
metadata.yaml for what the files hold, so that rosbags, ``mcap`` indexed readers and rosbag2 open
it.

    python -m tactile_iht.io reindex runs/sim_graph/<time>/bag

Per .mcap file of the directory (all ``*.mcap``, as ``ros2 bag reindex`` scans the folder):

- finished and consistent (footer, summary, indexes and records agree: :func:`verify_file`):
  kept byte for byte;
- otherwise every complete record is read in file order (a killed recorder's file ends at a
  record boundary or inside the record it was writing) and a new MCAP is written beside it
  (``.<name>.reindex.tmp``): the same schemas, channels (with their offered QoS and type hash
  metadata), messages (log time, publish time, sequence, bytes), metadata and attachment records,
  in new chunks (the original's compression), with chunk and message indexes, summary and footer.
  Only when it is complete and synced does it replace the original (``os.replace``); an error
  before that removes it and leaves the original untouched.
- Damage (a record cut off at the end, a chunk whose CRC or compression fails): the bytes that
  cannot be read are not thrown away: the original file is kept as ``<name>.orig`` (a hard link,
  else a copy) and the damage is reported.

metadata.yaml is then written (atomically) from the files: topics from the channels, counts and
times from the messages, ``custom_data`` from the existing metadata.yaml, else from the MCAP
metadata record :data:`~tactile_iht.io.writer.CUSTOM_DATA_RECORD` that BagWriter writes at the start.
A bag that :func:`verify_bag` finds consistent is left as it is.

Bad input raises :class:`ReindexError` (one line naming the problem) before anything is written:
a path that does not exist, a file instead of a bag directory, a directory without .mcap files,
a .mcap file that is empty or not MCAP, a metadata.yaml naming another storage.
Do not reindex a bag that a recorder is still writing.
"""
from __future__ import annotations

import io
import os
import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .reader import BagError, verify_bag, verify_file
from .types import normalize_type, type_hash
from .writer import CUSTOM_DATA_RECORD, bag_metadata, write_metadata

_MAGIC = b"\x89MCAP0\r\n"
_OPCODE_NAMES = {0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
                 0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
                 0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex",
                 0x0E: "SummaryOffset", 0x0F: "DataEnd"}


class ReindexError(BagError):
    """The path is not a bag that can be reindexed (nothing was written)."""


@dataclass
class FileReport:
    name: str
    rebuilt: bool
    """False: the file was finished and consistent and is kept as it was."""
    messages: dict[str, int]
    """Messages per topic in the file now."""
    damage: list[str] = field(default_factory=list)
    """What could not be read (a truncated record, a corrupt chunk); [] = every byte was used."""
    original: Path | None = None
    """Where the original bytes were kept (only with damage)."""


@dataclass
class ReindexResult:
    path: Path
    files: list[FileReport]
    changed: bool
    """False: the bag was consistent already and nothing was written."""

    @property
    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for f in self.files:
            for t, n in f.messages.items():
                out[t] = out.get(t, 0) + n
        return out

    @property
    def damaged(self) -> bool:
        return any(f.damage for f in self.files)

    def line(self) -> str:
        """One line saying what was done (the CLI prints it)."""
        n = sum(self.counts.values())
        if not self.changed:
            return f"{self.path}: finished and consistent ({n} messages); nothing changed"
        parts = []
        for f in self.files:
            if not f.rebuilt:
                parts.append(f"{f.name} kept")
            elif f.damage:
                parts.append(f"{f.name} rebuilt from the {sum(f.messages.values())} messages before the damage "
                             f"({'; '.join(f.damage)}); the original is kept as {f.original.name}")
            else:
                parts.append(f"{f.name} rebuilt ({sum(f.messages.values())} messages, every record kept)")
        return (f"{self.path}: " + ", ".join(parts) +
                f"; wrote metadata.yaml ({n} messages in {len(self.counts)} topics: {self.counts})")


# ---------------------------------------------------------------------------------------------
def _files(path: Path) -> list[Path]:
    if not path.exists():
        raise ReindexError(f"bag {path} does not exist")
    if not path.is_dir():
        raise ReindexError(f"{path} is a file, not a bag directory (give the folder that holds the .mcap "
                           "file and metadata.yaml)")
    meta = path / "metadata.yaml"
    if meta.exists():
        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information") or {}
        except (yaml.YAMLError, AttributeError):
            info = {}
        storage = info.get("storage_identifier", "mcap") if isinstance(info, dict) else "mcap"
        if storage != "mcap":
            raise ReindexError(f"bag {path} uses storage {storage!r}; only 'mcap' bags are reindexed here")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise ReindexError(f"{path} is not a bag: it holds no .mcap file")
    for f in files:
        size = f.stat().st_size
        with open(f, "rb") as fh:
            head = fh.read(len(_MAGIC))
        if size == 0:
            raise ReindexError(f"{f} is empty (0 bytes): nothing to recover")
        if not _MAGIC.startswith(head):
            raise ReindexError(f"{f} is not an MCAP file (it does not start with the MCAP magic bytes)")
        if len(head) < len(_MAGIC):
            raise ReindexError(f"{f} is {size} bytes, shorter than the MCAP magic: nothing to recover")
    return files


def _old_custom_data(path: Path) -> dict[str, str] | None:
    try:
        info = (yaml.safe_load((path / "metadata.yaml").read_text()) or {}).get("rosbag2_bagfile_information")
        cd = info.get("custom_data")
        return {str(k): str(v) for k, v in cd.items()} if isinstance(cd, dict) else None
    except (OSError, yaml.YAMLError, AttributeError):
        return None


def _iter_records(f, size: int, damage: list[str]):
    """(opcode, offset, body bytes) of every complete record after the magic, in file order; a
    record cut off by the end of the file ends the iteration (noted in damage). Stops after the
    footer."""
    pos = len(_MAGIC)
    f.seek(pos)
    while pos < size:
        head = f.read(9)
        if len(head) < 9:
            damage.append(f"truncated mid-record at byte {pos} of {size} (a record header cut after "
                          f"{len(head)} of 9 bytes)")
            return
        opcode, length = struct.unpack("<BQ", head)
        if pos + 9 + length > size:
            what = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
            damage.append(f"truncated mid-record at byte {pos} of {size} (a {what} record of {9 + length} bytes, "
                          f"{size - pos} present)")
            return
        body = f.read(length)
        yield opcode, pos, body
        pos += 9 + length
        if opcode == 0x02:  # Footer: the magic follows
            return


def _rebuild(src: Path, dst: Path) -> FileReport:
    """Write a finished MCAP at dst from the complete records of src."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
    from mcap.stream_reader import breakup_chunk
    from mcap.writer import CompressionType, Writer

    size = src.stat().st_size
    damage: list[str] = []
    counts: dict[str, int] = {}
    schema_ids: dict[int, int] = {}
    channels: dict[int, tuple[int, str]] = {}   # old id -> (new id, topic)
    pending: list[Any] = []                     # records before the first chunk tells the compression
    state: dict[str, Any] = {"writer": None, "header": None}
    out = open(dst, "xb")

    def writer() -> Writer:
        if state["writer"] is None:
            kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
            w = Writer(out, compression=kinds.get(state.get("compression", "zstd"), CompressionType.ZSTD))
            h = state["header"]
            w.start(profile=h.profile if h else "ros2",
                    library=(f"{h.library} + " if h and h.library else "") + "tactile_iht.io.reindex")
            state["writer"] = w
        return state["writer"]

    def add(rec) -> None:
        w = writer()
        if isinstance(rec, Schema):
            if rec.id not in schema_ids:
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data) if rec.id else 0
        elif isinstance(rec, Channel):
            if rec.id not in channels:
                new = w.register_channel(rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                                         dict(rec.metadata))
                channels[rec.id] = (new, rec.topic)
        elif isinstance(rec, Message):
            if rec.channel_id not in channels:
                damage.append(f"a message on unknown channel {rec.channel_id} skipped")
                return
            new, topic = channels[rec.channel_id]
            w.add_message(new, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            counts[topic] = counts.get(topic, 0) + 1
        elif isinstance(rec, Metadata):
            w.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)

    def emit(rec) -> None:
        if state["writer"] is None and "compression" not in state:
            pending.append(rec)
        else:
            add(rec)

    parsers = {0x03: Schema.read, 0x04: Channel.read, 0x0C: Metadata.read, 0x09: Attachment.read}
    try:
        with open(src, "rb") as f:
            for opcode, pos, body in _iter_records(f, size, damage):
                stream = ReadDataStream(io.BytesIO(body))
                try:
                    if opcode == 0x01:
                        state["header"] = Header.read(stream)
                    elif opcode == 0x05:
                        emit(Message.read(stream, len(body)))
                    elif opcode in parsers:
                        emit(parsers[opcode](stream))
                    elif opcode == 0x06:
                        chunk = Chunk.read(stream)
                        inner = breakup_chunk(chunk, validate_crc=True)
                        if "compression" not in state:
                            state["compression"] = chunk.compression
                            for rec in pending:
                                add(rec)
                            pending.clear()
                        for rec in inner:
                            add(rec)
                    elif opcode == 0x0F:   # DataEnd: the summary section follows (repeats schemas, channels)
                        continue
                except Exception as e:  # noqa: BLE001 - a record that does not parse is damage, skipped
                    what = _OPCODE_NAMES.get(opcode, f"opcode 0x{opcode:02x}")
                    damage.append(f"a {what} record at byte {pos} is corrupt ({type(e).__name__}: {e}), skipped")
        state.setdefault("compression", "zstd")
        for rec in pending:
            add(rec)
        writer().finish()
        out.flush()
        os.fsync(out.fileno())
    finally:
        out.close()
    return FileReport(src.name, True, counts, damage)


def _metadata_from_files(path: Path, files: list[Path], custom: dict[str, str] | None) -> dict[str, Any]:
    from mcap.reader import make_reader
    topics: dict[str, list] = {}        # topic -> [type, qos, rihs, count]
    file_counts = []
    first = last = None
    found_custom: dict[str, str] | None = None
    for file in files:
        with open(file, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            stats = summary.statistics
            for cid, ch in summary.channels.items():
                sc = summary.schemas.get(ch.schema_id)
                msgtype = normalize_type(sc.name) if sc is not None and sc.name else ""
                qos_text = ch.metadata.get("offered_qos_profiles", "")
                try:
                    qos = (yaml.safe_load(qos_text) or []) if qos_text else []
                except yaml.YAMLError:
                    qos = []
                rihs = ch.metadata.get("topic_type_hash", "")
                if not rihs and msgtype:
                    try:
                        rihs = type_hash(msgtype)
                    except Exception:  # noqa: BLE001 - a type outside the Jazzy store keeps no hash
                        rihs = ""
                entry = topics.setdefault(ch.topic, [msgtype, qos, rihs, 0])
                entry[3] += int(stats.channel_message_counts.get(cid, 0))
            n = int(stats.message_count)
            a, b = (int(stats.message_start_time), int(stats.message_end_time)) if n else (None, None)
            file_counts.append((a, b, n))
            if n:
                first = a if first is None else min(first, a)
                last = b if last is None else max(last, b)
            for m in reader.iter_metadata():
                if m.name == CUSTOM_DATA_RECORD:
                    found_custom = {str(k): str(v) for k, v in m.metadata.items()}
    labels = dict(found_custom or {})
    labels.update(custom or {})   # the old metadata.yaml's, where it has them
    return bag_metadata([f.name for f in files], [(t, *v) for t, v in topics.items()], first, last,
                        labels, file_counts)


def _keep_original(file: Path) -> Path:
    keep = file.with_name(file.name + ".orig")
    k = 2
    while keep.exists():
        keep = file.with_name(f"{file.name}.orig{k}")
        k += 1
    try:
        os.link(file, keep)
    except OSError:
        shutil.copy2(file, keep)
    return keep


def reindex_bag(path: str | os.PathLike) -> ReindexResult:
    """Reindex the bag directory at path (see the module docstring). Raises ReindexError for bad
    input, before anything is written."""
    path = Path(path)
    files = _files(path)
    if (path / "metadata.yaml").exists() and not verify_bag(path):
        return ReindexResult(path, [FileReport(f.name, False, verify_file(f)[1]) for f in files], changed=False)
    reports = []
    for file in files:
        problems, held = verify_file(file)
        if not problems:
            reports.append(FileReport(file.name, False, held))
            continue
        tmp = file.with_name(f".{file.name}.reindex.tmp")
        tmp.unlink(missing_ok=True)   # a reindex that was itself killed
        try:
            report = _rebuild(file, tmp)
            if report.damage:
                report.original = _keep_original(file)
            os.replace(tmp, file)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        reports.append(report)
    write_metadata(path, _metadata_from_files(path, files, _old_custom_data(path)))
    _fsync_dir(path)
    return ReindexResult(path, reports, changed=True)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
