"""Rerun's headless viewer driven from Python (``rerun.experimental.ViewerClient``): open an .rrd,
read what the viewer shows (views, timelines, blueprint), move the time cursor and take a
screenshot of one view. The viewer runs on the CPU (Mesa's lavapipe Vulkan driver) and its gRPC
server listens on 127.0.0.1 only.

    with HeadlessViewer() as v:
        v.open("runs/sim_graph/<time>/viewer.rrd")
        view = v.view("3D")
        img = v.screenshot(view, t=5.0)          # (H, W, 3) float in [0, 1], at 5 s on `time`
        v.set_contents(view, ["+ $origin/**", "- /world/taxels/**"])   # what the view shows

Needs ``libvulkan1`` and ``mesa-vulkan-drivers`` (:func:`vulkan_missing` says what is absent).
"""
from __future__ import annotations

import copy
import ctypes.util
import glob
import io
import os
import subprocess
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from .logger import TIMELINE
from .server import BIND, free_port, rerun_executable, stop_server


def vulkan_missing() -> str:
    """Why the headless viewer cannot render here ("" = it can)."""
    if ctypes.util.find_library("vulkan") is None:
        return "libvulkan1 is not installed (apt-get install libvulkan1 mesa-vulkan-drivers)"
    if not glob.glob("/usr/share/vulkan/icd.d/lvp_icd*.json"):
        return "no Vulkan driver (apt-get install mesa-vulkan-drivers: the lavapipe software renderer)"
    return ""


class HeadlessViewer:
    """A ``rerun --headless`` process and a client connected to it. window_size: logical points."""

    def __init__(self, window_size: str = "1200x700", start_timeout_s: float = 90.0, log: str | Path | None = None):
        from rerun.experimental import ViewerClient
        self.port = free_port()
        out = open(log, "w") if log else subprocess.DEVNULL
        self.proc = subprocess.Popen([rerun_executable(), "--headless", "--renderer", "vulkan", "--bind", BIND,
                                      "--port", str(self.port), "--window-size", window_size, "--hide-welcome-screen"],
                                     stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ),
                                     start_new_session=True)   # the CLI wraps a binary: stopped as a group
        deadline = time.monotonic() + start_timeout_s
        while True:
            try:
                self.client = ViewerClient.connect(f"rerun+http://{BIND}:{self.port}/proxy")
                self.client.get_state()
                break
            except Exception:  # noqa: BLE001 - not listening yet
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    self.close()
                    raise RuntimeError(f"rerun --headless did not start (exit {self.proc.poll()})")
                time.sleep(0.5)

    def open(self, rrd: str | os.PathLike, timeout_s: float = 120.0):
        """Open the file and wait until it is loaded (every chunk, its timelines known)."""
        self.client.open(str(Path(rrd).resolve()))
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.client.get_state()
            if not s.loading and s.recordings and s.recordings[0].timelines and s.views:
                return s
            if time.monotonic() > deadline:
                raise TimeoutError(f"{rrd} still loading after {timeout_s} s: {s.loading}")
            time.sleep(0.3)

    def state(self):
        return self.client.get_state()

    def view(self, view_class: str, origin: str | None = None):
        """The first view of that class ('3D', 'Tensor', 'TimeSeries', ...) and origin."""
        for v in self.state().views:
            if v.view_class == view_class and (origin is None or v.origin == origin):
                return v
        raise KeyError(f"no {view_class} view" + (f" on {origin}" if origin else ""))

    def timeline(self, name: str = TIMELINE):
        rec = self.state().recordings[0]
        for tl in rec.timelines:
            if tl.name == name:
                return tl
        raise KeyError(f"no timeline {name!r}; the recording has {[t.name for t in rec.timelines]}")

    def screenshot(self, view, t: float | None = None, timeline: str = TIMELINE, settle_tries: int = 10) -> np.ndarray:
        """The view as an (H, W, 3) float image in [0, 1]; t: seconds on the duration timeline
        (the cursor is paused there first). The viewer applies a new time or blueprint on a later
        frame (under load a screenshot right after a change showed the old contents), so shots
        are taken until two in a row are identical (at most `settle_tries`; the last is returned)."""
        import matplotlib.image as mpimg
        if t is not None:
            self.client.set_time(timeline, duration=float(t), play_state="paused")
        prev = None
        for _ in range(max(1, settle_tries)):
            img = mpimg.imread(io.BytesIO(self.client.take_screenshot(view.view_id)), format="png")[..., :3]
            if prev is not None and np.array_equal(img, prev):
                break
            prev = img
        return img

    def blueprint(self) -> dict:
        return self.client.get_blueprint().blueprint

    def set_contents(self, view, rules: Sequence[str]) -> None:
        """Replace the view's entity query: rerun's filter rules, one per string ('+ path/**',
        '- path/**'; '$origin' is the view's origin)."""
        bp = copy.deepcopy(self.blueprint())
        key, value = f"/view/{view.view_id}/ViewContents", {"ViewContents": {"query": list(rules)}}
        bp[key] = value
        self.client.set_blueprint(bp, of="recording")
        deadline = time.monotonic() + 10.0
        while self.blueprint().get(key) != value and time.monotonic() < deadline:   # (applied on a later frame)
            time.sleep(0.05)

    def close(self) -> None:
        """Stop the viewer: the CLI wrapper and the binary it started (its process group)."""
        stop_server(self.proc)

    def __enter__(self) -> "HeadlessViewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
