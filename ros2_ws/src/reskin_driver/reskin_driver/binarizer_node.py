"""binarizer_node: /reskin/raw (tesla) -> /reskin/tactile (sx, sy in {-1,0,1}, sz in {0,1}) with the
paper's time-derivative two-buffer rule (tactile_iht.tactile.binarizer), one output per input,
stamped with the input's stamp. Nothing is published until the 60-sample buffers are full.
"""
from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from tactile_iht import constants as C
from iht_ros.rosutil import SENSOR_QOS, cloud_fields, declare_config, run_node, set_process_scheduling, tactile_cloud
from tactile_iht.tactile.binarizer import Binarizer, BinarizerConfig


@dataclass
class BinarizerNodeConfig:
    """binarizer_node parameters."""

    binarizer: BinarizerConfig = field(default_factory=BinarizerConfig)
    """The two-buffer rule (thresholds in tesla, pad-axis mapping)."""
    reset_gap_s: float = 0.5
    """A gap between input stamps longer than this (sensor reconnect) restarts the buffers."""
    diagnostics_period_s: float = 1.0
    """Diagnostics publication period, s."""
    realtime_priority: int = 0
    """SCHED_FIFO priority (1-99) of every thread of the node; 0 = normal scheduling."""
    nice: int = 0
    """Added to the niceness of every thread of the node, DDS's included, when realtime_priority is 0.
    Negative values need CAP_SYS_NICE (else one warning); docs/sim_graph.md "Stale inputs"."""

    def __post_init__(self) -> None:
        if not -20 <= self.nice <= 19:
            raise ValueError(f"nice must be in [-20, 19], got {self.nice}")
        for name, hi in (("reset_gap_s", 60.0), ("diagnostics_period_s", 60.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= hi):
                raise ValueError(f"{name} must be in (0, {hi:g}] s, got {v}")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError(f"realtime_priority must be 0..99 (0 = normal scheduling), got {self.realtime_priority}")


class BinarizerNode(Node):
    def __init__(self) -> None:
        super().__init__("binarizer_node")
        self.cfg = declare_config(self, BinarizerNodeConfig)
        self.bin = Binarizer(self.cfg.binarizer)
        rt_error = set_process_scheduling(self.cfg.realtime_priority, self.cfg.nice)   # every thread, DDS's included
        if rt_error:
            self.get_logger().warning(rt_error)
        self.pub = self.create_publisher(PointCloud2, C.TOPIC_RESKIN_TACTILE, SENSOR_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, C.TOPIC_DIAGNOSTICS, 10)
        self.create_subscription(PointCloud2, C.TOPIC_RESKIN_RAW, self._on_raw, SENSOR_QOS)
        self.create_timer(self.cfg.diagnostics_period_s, self._diagnostics)
        self._proc_us: deque[float] = deque(maxlen=1000)
        self._arrivals: deque[float] = deque(maxlen=200)
        self._last_stamp: float | None = None
        self.counts = {"received": 0, "published": 0, "rejected": 0, "resets": 0}
        self._last_error = ""

    def _on_raw(self, msg: PointCloud2) -> None:
        t0 = time.perf_counter()
        self.counts["received"] += 1
        self._arrivals.append(time.monotonic())
        try:
            b = cloud_fields(msg, ("bx", "by", "bz"))
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            if self._last_stamp is not None and abs(stamp - self._last_stamp) > self.cfg.reset_gap_s:
                self.bin.reset()
                self.counts["resets"] += 1
            self._last_stamp = stamp
            signs = self.bin.update(b)
        except ValueError as e:
            self.counts["rejected"] += 1
            self._last_error = str(e)
            self.get_logger().warning(f"rejected /reskin/raw message: {e}", throttle_duration_sec=5.0)
            return
        if signs is not None:
            n = signs.shape[0]
            full = np.zeros((C.NUM_TAXELS, 3))
            full[:n] = signs[:C.NUM_TAXELS]
            out = tactile_cloud(msg.header.stamp, full)
            if n < C.NUM_TAXELS:       # a smaller board (5X): only its first n points, like /reskin/raw
                out.width, out.row_step = n, n * out.point_step
                out.data = bytes(out.data)[:n * out.point_step]
            self.pub.publish(out)
            self.counts["published"] += 1
        self._proc_us.append(1e6 * (time.perf_counter() - t0))

    def _diagnostics(self) -> None:
        st = DiagnosticStatus(name=f"{self.get_name()}: binarizer", hardware_id="reskin")
        a = list(self._arrivals)
        rate = (len(a) - 1) / (a[-1] - a[0]) if len(a) > 2 and a[-1] > a[0] else 0.0
        stale = not a or time.monotonic() - a[-1] > 0.5
        if stale:
            st.level, st.message = DiagnosticStatus.WARN, "no input on /reskin/raw"
        elif not self.bin.ready:
            st.level, st.message = DiagnosticStatus.WARN, "filling buffers"
        else:
            st.level, st.message = DiagnosticStatus.OK, f"binarizing at {rate:.1f} Hz"
        p = np.asarray(self._proc_us) if self._proc_us else np.zeros(1)
        vals = {"input_rate_hz": f"{rate:.2f}", **self.counts, "process_p50_us": f"{np.percentile(p, 50):.0f}",
                "process_p99_us": f"{np.percentile(p, 99):.0f}", "process_max_us": f"{p.max():.0f}",
                "last_error": self._last_error}
        st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)


def main(args=None) -> int:
    return run_node(BinarizerNode, args, deferred_stop=True)   # a stop never cuts a callback short


if __name__ == "__main__":
    raise SystemExit(main())
