"""An .rrd file after the fact, through the rerun CLI: its chunk count (``rerun rrd stats``) and
its compaction (``rerun rrd optimize``: chunks of one entity merged, the blueprint kept).

    chunk_count("viewer.rrd")        # e.g. 1133 as the SDK wrote it
    compact("viewer.rrd")            # (1133, 120): rewritten in place
"""
from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

from .server import rerun_executable


def _run(args: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    return subprocess.run([rerun_executable(), *args], capture_output=True, text=True, timeout=timeout_s)


def chunk_count(path: str | os.PathLike, timeout_s: float = 120.0) -> int:
    """Chunks in the .rrd (all its stores: the recording and its blueprint)."""
    r = _run(["rrd", "stats", "--no-decode", str(path)], timeout_s)
    m = re.search(r"num_chunks\s*=\s*([\d\s]+?)\s*$", r.stdout, re.MULTILINE)
    if r.returncode != 0 or m is None:
        raise RuntimeError(f"rerun rrd stats {path} failed (exit {r.returncode}): {r.stderr.strip()[-300:]}")
    return int(re.sub(r"\s", "", m.group(1)))


def compact(path: str | os.PathLike, timeout_s: float = 300.0) -> tuple[int, int]:
    """Rewrite the .rrd with its chunks compacted (``rerun rrd optimize`` into a file beside it,
    then renamed over it: the original stays until the compacted file is complete). Returns the
    chunk counts (before, after). Raises RuntimeError (the file is left as it was) on failure."""
    path = Path(path)
    before = chunk_count(path)
    tmp = path.with_name(f".{path.name}.compact.rrd")
    try:
        r = _run(["rrd", "optimize", str(path), "-o", str(tmp)], timeout_s)
        if r.returncode != 0 or not tmp.exists():
            raise RuntimeError(f"rerun rrd optimize {path} failed (exit {r.returncode}): {r.stderr.strip()[-300:]}")
        after = chunk_count(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return before, after


def entity_times(path: str | os.PathLike, timeline: str = "time") -> dict[str, "np.ndarray"]:
    """Per entity path of the recording, the sorted times (s) of its rows on a duration
    timeline; static-only entities are absent. Read with rerun's own chunk reader."""
    import numpy as np
    from rerun.chunk import RrdReader
    out: dict[str, list] = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        if c.is_static or timeline not in c.timeline_names:
            continue
        col = c.to_record_batch().column(timeline)
        out.setdefault(c.entity_path, []).append(col.cast("int64").to_numpy(zero_copy_only=False) / 1e9)
    return {e: np.sort(np.concatenate(v)) for e, v in out.items()}


def timeline_types(path: str | os.PathLike) -> dict[str, str]:
    """Arrow type of every index column of the recording, e.g. {"time": "duration[ns]", ...}."""
    from rerun.chunk import RrdReader
    out: dict[str, str] = {}
    for c in RrdReader(str(path)).stream().to_chunks():
        schema = c.to_record_batch().schema
        for name in c.timeline_names:
            out[name] = str(schema.field(name).type)
    return out


def blueprint_views(path: str | os.PathLike) -> dict[str, dict]:
    """The views of the blueprint stored in the .rrd: {view id: {"class", "name", "origin",
    "query"}} plus "time_panel": {"timeline"} (the last blueprint store of the file)."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    stores = reader.blueprints()
    if not stores:
        return {}
    views: dict[str, dict] = {}

    def first(rb, name):
        return rb.column(name).to_pylist()[-1][0] if name in rb.schema.names else None

    for c in reader.stream(store=stores[-1]).to_chunks():
        rb = c.to_record_batch()
        parts = c.entity_path.strip("/").split("/")
        if parts[0] == "view" and len(parts) >= 2:
            v = views.setdefault(parts[1], {})
            if len(parts) == 2:
                v.update({"class": first(rb, "ViewBlueprint:class_identifier"),
                          "name": first(rb, "ViewBlueprint:display_name"),
                          "origin": first(rb, "ViewBlueprint:space_origin")})
            elif parts[2] == "ViewContents":
                v["query"] = rb.column("ViewContents:query").to_pylist()[-1]
        elif parts[0] == "time_panel":
            views["time_panel"] = {"timeline": first(rb, "TimePanelBlueprint:timeline")}
    return views


def chunk_summary(path: str | os.PathLike) -> dict[str, int]:
    """Chunks of the recording and of its blueprint(s), and ``parts``: the distinct (entity path,
    static or temporal) pairs of the recording, the fewest chunks it could be stored in."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    rec = reader.stream().to_chunks()
    blueprint = sum(len(reader.stream(store=s).to_chunks()) for s in reader.blueprints())
    return {"recording": len(rec), "blueprint": blueprint, "parts": len({(c.entity_path, c.is_static) for c in rec})}
