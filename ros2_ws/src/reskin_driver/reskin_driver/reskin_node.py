"""reskin_node: the ReSkin palm board over serial -> /reskin/raw (PointCloud2, tesla, deg C).

All logic (framing, validation, baseline, staleness, reconnect) is in
tactile_iht.hw.reskin_device; this file is parameters, topics and message conversion.
A missing port, or any other open failure, is reported (log, /diagnostics) and retried with
back-off; the node keeps running. Service ~/rezero (std_srvs/Trigger) takes a new baseline from the
next baseline_samples frames; after a reconnect the baseline is re-taken only if the skin is at
rest (diagnostics key ``baseline`` says which happened).
"""
from __future__ import annotations

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from tactile_iht import constants as C
from tactile_iht.hw.reskin_device import ReskinConfig, ReskinDevice, ReskinReading, status_summary
from iht_ros.rosutil import SENSOR_QOS, declare_config, raw_cloud, run_node, set_process_scheduling, stamp_from_seconds


class ReskinNode(Node):
    def __init__(self) -> None:
        super().__init__("reskin_node")
        self.cfg = declare_config(self, ReskinConfig)
        # every thread, DDS's included, before the reader thread starts (it inherits it)
        rt_error = set_process_scheduling(self.cfg.realtime_priority, self.cfg.nice)
        if rt_error:
            self.get_logger().warning(rt_error)
        if self.cfg.num_chips > C.NUM_TAXELS:
            raise ValueError(f"num_chips={self.cfg.num_chips}: the pad has only {C.NUM_TAXELS} taxel positions")
        self.pub = self.create_publisher(PointCloud2, C.TOPIC_RESKIN_RAW, SENSOR_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, C.TOPIC_DIAGNOSTICS, 10)
        self.create_service(Trigger, "~/rezero", self._rezero)
        self.dev = ReskinDevice(self.cfg, self._publish, log=self._log)
        self.create_timer(self.cfg.diagnostics_period_s, self._diagnostics)
        self.dev.start()
        self.get_logger().info(f"reading {self.cfg.format} frames of {self.cfg.num_chips} chips from {self.cfg.port}")

    def _log(self, level: str, msg: str) -> None:
        # one call site per severity: rclpy refuses a call site whose severity changes
        lg = self.get_logger()
        if level == "error":
            lg.error(msg, throttle_duration_sec=5.0)
        elif level == "warn":
            lg.warning(msg, throttle_duration_sec=5.0)
        else:
            lg.info(msg)

    def _publish(self, r: ReskinReading) -> None:
        n = self.cfg.num_chips
        field = np.zeros((C.NUM_TAXELS, 3))
        temp = np.zeros(C.NUM_TAXELS)
        field[:n], temp[:n] = r.field_t, r.temperature_c
        msg = raw_cloud(stamp_from_seconds(r.stamp), field, temp)
        if n < C.NUM_TAXELS:   # a smaller board (5X): only its first n points
            msg.width, msg.row_step = n, n * msg.point_step
            msg.data = bytes(msg.data)[:n * msg.point_step]
        if not self.context.ok():      # shutting down (SIGINT/SIGTERM): close() follows
            return
        try:
            self.pub.publish(msg)
        except Exception:
            if self.context.ok():
                raise

    def _rezero(self, request, response):
        self.dev.rezero()
        response.success = True
        response.message = f"re-zeroing from the next {self.cfg.baseline_samples} valid samples"
        return response

    def _diagnostics(self) -> None:
        s = self.dev.status()
        st = DiagnosticStatus(name=f"{self.get_name()}: ReSkin {self.cfg.port}", hardware_id=self.cfg.port)
        level, st.message = status_summary(s)
        st.level = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR}[level]
        temps = s.temperature_c or [float("nan")]
        vals = {"rate_hz": f"{s.rate_hz:.2f}", "delivered": s.delivered, "bad_frames": s.bad_frames,
                "duplicates": s.duplicates, "garbage_bytes": s.garbage_bytes, "reconnects": s.reconnects,
                "stale_events": s.stale_events, "open_failures": s.open_failures,
                "last_sample_age_s": f"{s.last_sample_age_s:.3f}", "stale": s.stale,
                "over_temperature": s.over_temperature, "overtemp_frames": s.overtemp_frames,
                "baseline": s.baseline, "rezeroed_at_reconnect": s.rezeroed_at_reconnect,
                "baseline_kept": s.baseline_kept, "last_error": s.last_error,
                "temperature_min_c": f"{min(temps):.1f}", "temperature_max_c": f"{max(temps):.1f}"}
        st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(arr)

    def close(self) -> None:
        self.dev.stop()


def main(args=None) -> int:
    return run_node(ReskinNode, args, deferred_stop=True)   # the reader thread stops before the context goes


if __name__ == "__main__":
    raise SystemExit(main())
