"""Rerun visualization: :class:`RerunLogger` (the system's entities), :func:`log_bag` (bag
replay), :func:`start_server` (a 127.0.0.1 rerun server with a memory limit), and
``python -m tactile_iht.viz BAG --rrd out.rrd``."""
from .logger import RerunLogger, heat_colors
from .replay import log_bag
from .server import start_server

__all__ = ["RerunLogger", "heat_colors", "log_bag", "start_server"]
