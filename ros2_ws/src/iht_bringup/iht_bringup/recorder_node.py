"""recorder_node: records the graph's topics to a rosbag2 directory (MCAP), like
``ros2 bag record``, through tactile_iht.io.BagWriter.

The contract topics (iht_bringup.graph_monitor.TOPICS) are subscribed at start with the
contract's QoS, before any publisher exists: a publisher that appears later is matched in the
same discovery exchange that makes it known (both sides), not after the next discovery tick and
a second exchange for a new subscription, so a publisher the recorder has found already sends to
it (what sim_graph relies on when it waits for the recording lines). Any other topic is subscribed once
a publisher exists. Either way the QoS follows the publishers (best effort if any publisher is
best effort, transient local only if all are; a subscription is replaced when a publisher it
cannot match appears) with a deep queue. A topic enters the bag (channel record, offered QoS
in metadata.yaml) when its publisher is discovered or its first message arrives, whichever is
first, with one log line, ``recording <topic> [<type>] ...`` (sim_graph waits for these lines
before it lets the simulation start); its first message is one more, ``receiving <topic>``.
Messages arrive serialized (``raw=True``) and are written as they are, never deserialized. The
timers (drain, discovery, flush) run on the steady clock even with use_sim_time: a simulation
that holds its time still must not stop the drain.

Why a drain timer: rclpy's executor costs several hundred microseconds of CPU per callback
(it rebuilds its wait set each time), which at ~900 messages/s is most of a core on a busy
machine. The subscriptions therefore belong to a helper node that is never spun; a timer of
this node takes every waiting message from each of them (``drain_period_s``), so the executor
wakes ~200 times a second instead of once per message. The receive time is the middleware's
reception timestamp (system clock), or the node clock with use_sim_time.

Stopping: SIGINT / SIGTERM are stop *requests* (``run_node(..., deferred_stop=True)``): they
never interrupt a callback, so no write is cut in half (rclpy's own SIGINT handling raised
KeyboardInterrupt wherever the main thread was, often inside the MCAP writer's chunk
finalization, and the bag was then finished from that half-updated state). The spin loop ends
after the current callback; :meth:`RecorderNode.close` then takes what is still waiting (at most
one queue depth per topic, the context still up), destroys the subscriptions, and only then
finishes the bag (summary + metadata.yaml) and prints its closing line with the counts
written. Nothing writes after that. A SIGKILL leaves an MCAP readable up to its last chunk
(chunks reach the file at least every ``flush_interval_s``).
"""
from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from tactile_iht.io import TOPIC_TYPES, BagWriter, qos_dict
from iht_ros.rosutil import declare_config, run_node

from .graph_monitor import TOPICS as CONTRACT_TOPICS


@dataclass
class RecorderConfig:
    output: str = ""
    """Bag directory to create (must not exist); "" = ./rosbag2_<YYYY_MM_DD-HH_MM_SS> in the working directory."""
    topics: tuple[str, ...] = tuple(TOPIC_TYPES)
    """Topics to record (default: the contract topics, /policy/extrinsics and /policy/action)."""
    labels: str = ""
    """Comma-separated key=value pairs stored in metadata.yaml custom_data, e.g. "policy=s3_axis,object=cylinder,tilt_deg=0"."""
    queue_depth: int = 1000
    """Subscription history depth: messages the executor may fall behind by before any is dropped."""
    chunk_size: int = 1 << 20
    """MCAP chunk size, bytes (uncompressed)."""
    flush_interval_s: float = 1.0
    """A chunk older than this is written to the file even if not full (what a SIGKILL can lose), s."""
    compression: str = "zstd"
    """MCAP chunk compression: zstd, lz4 or none."""
    discovery_period_s: float = 0.5
    """How often to look for publishers of topics not yet subscribed, s."""
    drain_period_s: float = 0.005
    """How often the waiting messages are taken from the subscriptions and written, s (queue_depth must cover it)."""

    def __post_init__(self) -> None:
        if not self.topics or any(not t.startswith("/") for t in self.topics):
            raise ValueError(f"topics must be absolute topic names, got {list(self.topics)}")
        if self.queue_depth < 1:
            raise ValueError(f"queue_depth must be >= 1, got {self.queue_depth}")
        if not (0.0 < self.drain_period_s <= 0.5):
            raise ValueError(f"drain_period_s must be in (0, 0.5] s, got {self.drain_period_s}")
        if not (0.0 < self.flush_interval_s <= 60.0):
            raise ValueError(f"flush_interval_s must be in (0, 60] s, got {self.flush_interval_s}")
        if not (0.0 < self.discovery_period_s <= 60.0):
            raise ValueError(f"discovery_period_s must be in (0, 60] s, got {self.discovery_period_s}")
        if self.chunk_size < 1024:
            raise ValueError(f"chunk_size must be >= 1024 bytes, got {self.chunk_size}")
        if self.compression not in ("zstd", "lz4", "none"):
            raise ValueError(f"compression must be zstd, lz4 or none, got {self.compression!r}")
        parse_labels(self.labels)


def parse_labels(text: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"labels must be key=value pairs separated by commas, got {item!r} in {text!r}")
        out[key.strip()] = value.strip()
    return out


def _qos_name(policy) -> str:
    return policy.name.lower()


def _message_class(msgtype: str):
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder_node")
        self.cfg = declare_config(self, RecorderConfig)
        out = self.cfg.output or os.path.join(os.getcwd(), time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))
        self.writer = BagWriter(out, chunk_size=self.cfg.chunk_size, flush_interval_s=self.cfg.flush_interval_s,
                                compression=self.cfg.compression, custom_data=parse_labels(self.cfg.labels))
        self._subs: dict[str, tuple[object, str]] = {}  # topic -> (subscription, reliability)
        self._types: dict[str, str] = {}  # topic -> message type of its subscription
        self._in_bag: set[str] = set()  # topics with a channel in the bag
        self._receiving: set[str] = set()  # topics with a message taken (logged once)
        self._refused: set[str] = set()  # topics already reported as unrecordable (log once)
        # Owns the subscriptions; never added to an executor (see the module docstring).
        self._io = Node(f"{self.get_name()}_io", context=self.context, start_parameter_services=False)
        for topic in self.cfg.topics:
            if topic in CONTRACT_TOPICS and topic in TOPIC_TYPES:
                contract = CONTRACT_TOPICS[topic][1]
                self._subscribe(topic, TOPIC_TYPES[topic], QoSProfile(
                    history=HistoryPolicy.KEEP_LAST, depth=self.cfg.queue_depth,
                    reliability=contract.reliability, durability=contract.durability))
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._closed = False
        # Wall-clock timers, whatever use_sim_time says: on the node clock a simulation that holds
        # its time still (lockstep, waiting for the policy's first command) would stop the drain,
        # and the queues would fill with nothing taken.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timers = [self.create_timer(self.cfg.drain_period_s, self._drain, clock=steady),
                        self.create_timer(self.cfg.discovery_period_s, self._discover, clock=steady),
                        self.create_timer(min(0.5, self.cfg.flush_interval_s), self.writer.flush_if_due, clock=steady)]
        self.get_logger().info(f"recording {len(self.cfg.topics)} topics to {self.writer.path}")
        self._discover()

    def _adapted_qos(self, topic: str, msgtype: str | None = None,
                     publishers: list | None = None) -> tuple[QoSProfile, list[dict], str] | None:
        """The QoS for topic's publishers (those of msgtype, if given; `publishers`: the graph's
        list already taken, else it is queried), their offered profiles and the reliability chosen;
        None without such a publisher."""
        if publishers is None:
            publishers = self.get_publishers_info_by_topic(topic)
        pubs = [p for p in publishers if msgtype is None or p.topic_type == msgtype]
        if not pubs:
            return None
        profiles = [p.qos_profile for p in pubs]
        best_effort = any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in profiles)
        transient = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.cfg.queue_depth,
                         reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)
        offered = [qos_dict(_qos_name(q.reliability), _qos_name(q.durability), _qos_name(q.history), q.depth,
                            _qos_name(q.liveliness)) for q in profiles]
        return qos, offered, _qos_name(qos.reliability)

    def _subscribe(self, topic: str, msgtype: str, qos: QoSProfile) -> bool:
        try:
            cls = _message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as e:
            self._refuse(topic, f"{topic}: cannot load message type {msgtype!r} ({e}); not recorded")
            return False
        sub = self._io.create_subscription(cls, topic, lambda _msg: None, qos, raw=True)
        self._subs[topic] = (sub, _qos_name(qos.reliability))
        self._types[topic] = msgtype
        return True

    def _add_to_bag(self, topic: str, offered: list[dict] | None = None) -> None:
        """The topic's channel in the bag, with its publishers' offered QoS (once per topic)."""
        if topic in self._in_bag:
            return
        if offered is None:
            adapted = self._adapted_qos(topic, self._types[topic])
            offered = adapted[1] if adapted is not None else []
        self.writer.add_topic(topic, self._types[topic], offered)
        self._in_bag.add(topic)
        sub_rel = self._subs[topic][1] if topic in self._subs else "?"
        self.get_logger().info(f"recording {topic} [{self._types[topic]}] ({sub_rel}, depth {self.cfg.queue_depth})")

    def _discover(self) -> None:
        for topic in self.cfg.topics:
            # The publishers' types, not the graph's: the graph also lists this node's own
            # subscription (contract topics are subscribed before any publisher exists).
            # One look at the graph per topic: a second query could find the publisher gone (the
            # graph stopping node by node), which ended the recorder with a TypeError at a stop.
            publishers = self.get_publishers_info_by_topic(topic)
            types = sorted({p.topic_type for p in publishers})
            if not types:
                continue
            msgtype = TOPIC_TYPES.get(topic) or types[0]
            if msgtype not in types:
                self._refuse(topic, f"{topic} is published as {types}, expected {msgtype}; not recorded")
                continue
            qos, offered, reliability = self._adapted_qos(topic, msgtype, publishers)
            if topic in self._subs:
                if self._subs[topic][1] == "reliable" and reliability != "reliable":
                    # A best-effort publisher joined: a reliable subscription would never match it.
                    self.get_logger().warn(f"{topic}: a best-effort publisher appeared; resubscribing best effort")
                    self._drain_topic(topic)   # what the old subscription holds is written first
                    self._io.destroy_subscription(self._subs.pop(topic)[0])
                elif topic in self._in_bag:
                    continue
            if topic not in self._subs and not self._subscribe(topic, msgtype, qos):
                continue
            self._add_to_bag(topic, offered)

    def _refuse(self, topic: str, text: str) -> None:
        if topic not in self._refused:
            self._refused.add(topic)
            self.get_logger().error(text)

    def _drain(self) -> None:
        """Take the waiting messages from every subscription and write them: at most one queue
        depth per subscription per call (what its queue can hold), so a publisher faster than
        the writer cannot keep one call, or the final drain of close(), going for ever."""
        for topic in list(self._subs):
            self._drain_topic(topic)

    def _drain_topic(self, topic: str) -> None:
        write, clock, depth = self.writer.write, self.get_clock(), self.cfg.queue_depth
        sub = self._subs[topic][0]
        with sub.handle:
            for _ in range(depth):
                taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    break
                if topic not in self._receiving:
                    self._receiving.add(topic)
                    self._add_to_bag(topic)   # (before its publisher's discovery tick)
                    self.get_logger().info(f"receiving {topic}")
                data, info = taken
                recv = info.get("received_timestamp", 0)
                if self._sim_time or not recv:
                    recv = clock.now().nanoseconds
                write(topic, data, recv, info.get("source_timestamp") or None)

    def close(self) -> None:
        """Finish the recording (run_node calls it after the spin loop, the context still up):
        no timer fires again, the last drain takes what is waiting, the subscriptions go, and
        only then is the bag finished. Raises BagWriteError if a write was interrupted (the bag
        is then left unfinished, never finished with counts the file does not hold)."""
        if self._closed:
            return
        self._closed = True
        for t in self._timers:
            t.cancel()
        try:
            self._drain()  # what arrived since the last tick
        except Exception as e:  # noqa: BLE001 - the context may be shut down already; close the bag anyway
            print(f"[recorder_node] last drain skipped: {e}", flush=True)
        for sub, _ in self._subs.values():
            self._io.destroy_subscription(sub)
        self._subs.clear()
        self._io.destroy_node()
        path = self.writer.close()
        counts = self.writer.message_counts
        # print, not the logger: one line on stdout that the supervisor and the tests read.
        print(f"[recorder_node] bag closed: {path} ({sum(counts.values())} messages: {counts})", flush=True)


def main(args=None) -> int:
    return run_node(RecorderNode, args, deferred_stop=True)


if __name__ == "__main__":
    raise SystemExit(main())
