"""SIGINT as the stop signal of the project's plain-Python programs (emulators, supervisor, viewer)."""
from __future__ import annotations

import signal


def stop_on_sigint() -> None:
    """Make SIGINT raise KeyboardInterrupt even if this process started with SIGINT ignored.

    A background job of a non-interactive shell (`cmd &` in a script, `(cmd &)`) starts with SIGINT
    and SIGQUIT set to SIG_IGN, and Python then keeps SIG_IGN instead of installing its handler, so
    SIGINT (the way the tests, the supervisor and users stop these programs) did nothing. rclpy
    nodes install their own handler and do not need this."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
