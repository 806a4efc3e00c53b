"""A local rerun server for live viewing: the ``rerun`` CLI with its gRPC proxy and web viewer
bound to 127.0.0.1 and a memory limit (the SDK's serve functions cannot choose the bind
address). Open ``http://127.0.0.1:<web_port>`` in a browser, or run ``rerun --connect``."""
from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

BIND = "127.0.0.1"


def rerun_executable() -> str:
    """The rerun CLI next to this Python (the venv), else on PATH."""
    local = Path(sys.executable).with_name("rerun")
    if local.exists():
        return str(local)
    found = shutil.which("rerun")
    if not found:
        raise FileNotFoundError("the rerun CLI (rerun-sdk) is not installed")
    return found


def free_port() -> int:
    with socket.socket() as s:
        s.bind((BIND, 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout_s: float = 15.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex((BIND, port)) == 0:
                return True
        time.sleep(0.1)
    return False


def start_server(grpc_port: int = 9876, web_port: int = 9090, memory_limit: str = "1GB", web: bool = True,
                 env: dict | None = None) -> tuple[subprocess.Popen, str]:
    """Start ``rerun --serve-web`` (or ``--serve-grpc`` when web is False) on 127.0.0.1.
    Returns (process, gRPC URL for RerunLogger(connect_url=...)). The caller stops it with
    :func:`stop_server` (the ``rerun`` CLI is a wrapper that starts the viewer binary as a child,
    so the server runs in its own process group and is stopped as a group)."""
    cmd = [rerun_executable(), "--serve-web" if web else "--serve-grpc", "--bind", BIND, "--port", str(grpc_port),
           "--server-memory-limit", memory_limit]
    if web:
        cmd += ["--web-viewer-port", str(web_port)]
    proc = subprocess.Popen(cmd, env=dict(os.environ if env is None else env), stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT, start_new_session=True)
    if not wait_for_port(grpc_port):
        stop_server(proc, timeout_s=1.0)
        raise RuntimeError(f"rerun server did not open {BIND}:{grpc_port} ({' '.join(cmd)})")
    return proc, f"rerun+http://{BIND}:{grpc_port}/proxy"


def stop_server(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Stop a server from :func:`start_server` and every process it started (SIGTERM to its
    process group, SIGKILL after timeout_s)."""
    import signal
    if proc.poll() is not None and not _group_alive(proc.pid):
        return
    for sig, wait in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        end = time.monotonic() + wait
        while time.monotonic() < end:
            if proc.poll() is not None and not _group_alive(proc.pid):
                return
            time.sleep(0.05)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except (ProcessLookupError, PermissionError):
        return False
